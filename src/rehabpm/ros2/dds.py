"""The DDS side of the bridges: one Cyclone DDS participant per process, safe network defaults.

Defaults keep the robot off the network: **loopback only, multicast off**,
discovery by unicast to the local host's participant ports. The DDS domain
is ``ROS_DOMAIN_ID`` if set (as ROS 2 does), else 0. Leaving loopback is an
explicit option (:class:`NetworkOptions` ``interface`` and ``peers``), never a
default; docs/ros2.md says how to join from a ROS 2 machine.

Quality of service follows ROS 2's defaults (``rmw_qos_profile_default``):
reliable, volatile, keep last 10, with XCDR1 data (what ROS 2's
``rmw_cyclonedds_cpp`` writes). :func:`ros2_qos` builds it; subscriptions to
commands keep only the newest sample (:func:`latest_only_qos`), so a flood of
commands is absorbed inside DDS and never queues up in Python.
"""

from __future__ import annotations

import os
import re
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any
from xml.sax.saxutils import escape

__all__ = [
    "LOOPBACK_CONFIG_XML",
    "NetworkError",
    "NetworkOptions",
    "cyclone_config_xml",
    "latest_only_qos",
    "participant",
    "ros2_qos",
]

MAX_DOMAIN_ID = 232
"""The largest domain id ROS 2 allows on Linux (port numbers, REP 2005 / DDS spec)."""
MAX_PARTICIPANTS_PER_HOST = 32
"""Participant indices probed by unicast discovery on each peer (multicast off)."""


class NetworkError(ValueError):
    """Network options that are invalid (a domain out of range, an unsafe combination)."""


def _domain_from_environment() -> int:
    raw = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not raw:
        return 0
    if not raw.isdigit() or not 0 <= int(raw) <= MAX_DOMAIN_ID:
        raise NetworkError(
            f"ROS_DOMAIN_ID={raw!r}: expected an integer in 0..{MAX_DOMAIN_ID} (as ROS 2 requires)"
        )
    return int(raw)


@dataclass(frozen=True)
class NetworkOptions:
    """Where the DDS participant talks.

    Attributes:
        domain_id: DDS domain; ``None``: ``ROS_DOMAIN_ID`` or 0.
        interface: network interface to use (``"lo"``, the default, keeps
            everything on this host). Anything else leaves loopback and must be
            asked for explicitly.
        multicast: allow multicast discovery and data (off by default).
        peers: unicast discovery addresses (default: this host only).
    """

    domain_id: int | None = None
    interface: str = "lo"
    multicast: bool = False
    peers: tuple[str, ...] = ("127.0.0.1",)
    extra: dict = field(default_factory=dict, compare=False, repr=False)

    def resolved_domain(self) -> int:
        domain = _domain_from_environment() if self.domain_id is None else self.domain_id
        if not 0 <= int(domain) <= MAX_DOMAIN_ID:
            raise NetworkError(f"domain_id {domain}: expected 0..{MAX_DOMAIN_ID}")
        return int(domain)

    @property
    def loopback_only(self) -> bool:
        return self.interface == "lo" and not self.multicast

    def describe(self) -> dict:
        """:meth:`to_dict` and whether the options keep to loopback (for reports)."""
        return {**self.to_dict(), "loopback_only": self.loopback_only}

    def to_dict(self) -> dict:
        """The options as JSON data, the domain resolved (what a sidecar's config
        carries); :meth:`from_dict` reads them back."""
        return {
            "domain_id": self.resolved_domain(),
            "interface": self.interface,
            "multicast": self.multicast,
            "peers": list(self.peers),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> NetworkOptions:
        """Options from data: :meth:`to_dict`'s (or :meth:`describe`'s, whose
        ``loopback_only`` follows from the rest), or a command line's flags. A value
        that is absent or ``None`` takes the default (``domain_id``: ``ROS_DOMAIN_ID``
        or 0; ``peers``: this host; an empty list is no peer)."""
        unknown = sorted(set(data) - {*_FIELDS, "loopback_only"})
        if unknown:
            raise NetworkError(f"network options: unknown keys {unknown}")
        given = {key: data[key] for key in _FIELDS if data.get(key) is not None}
        if "peers" in given:
            given["peers"] = tuple(given["peers"])
        return cls(**given)


_FIELDS = ("domain_id", "interface", "multicast", "peers")


def cyclone_config_xml(options: NetworkOptions) -> str:
    """The Cyclone DDS configuration of ``options`` (an XML string)."""
    if not re.fullmatch(r"[A-Za-z0-9_.:-]+", options.interface):
        raise NetworkError(f"interface {options.interface!r}: not an interface name or address")
    for peer in options.peers:
        if not re.fullmatch(r"[A-Za-z0-9_.:\[\]-]+", peer):
            raise NetworkError(f"peer {peer!r}: not a host name or address")
    peers = "".join(f'<Peer address="{escape(p)}"/>' for p in options.peers)
    multicast = "true" if options.multicast else "false"
    return (
        '<CycloneDDS><Domain Id="any">'
        f'<General><Interfaces><NetworkInterface name="{escape(options.interface)}"/></Interfaces>'
        f"<AllowMulticast>{multicast}</AllowMulticast></General>"
        "<Discovery><ParticipantIndex>auto</ParticipantIndex>"
        f"<MaxAutoParticipantIndex>{MAX_PARTICIPANTS_PER_HOST}</MaxAutoParticipantIndex>"
        f"<Peers>{peers}</Peers></Discovery>"
        "</Domain></CycloneDDS>"
    )


LOOPBACK_CONFIG_XML = cyclone_config_xml(NetworkOptions(domain_id=0))
"""The default configuration (what a ROS 2 node on this host needs too, docs/ros2.md)."""

_lock = threading.Lock()
_participants: dict[int, tuple[NetworkOptions, object, object]] = {}


def participant(options: NetworkOptions | None = None):
    """The process's participant on ``options``' domain (created once, then shared).

    Cyclone DDS configures a domain once per process: asking again for the same
    domain with different network options is refused rather than silently ignored.
    """
    from cyclonedds.domain import Domain, DomainParticipant

    options = options or NetworkOptions()
    domain_id = options.resolved_domain()
    with _lock:
        known = _participants.get(domain_id)
        if known is not None:
            if known[0] != options:
                raise NetworkError(
                    f"DDS domain {domain_id} is already open in this process with "
                    f"{known[0].describe()}; asked for {options.describe()}"
                )
            return known[2]
        domain = Domain(domain_id, cyclone_config_xml(options))
        dp = DomainParticipant(domain_id)
        _participants[domain_id] = (options, domain, dp)
        return dp


def ros2_qos(depth: int = 10, *, reliable: bool = True, transient_local: bool = False):
    """ROS 2's default profile: reliable, volatile, keep last ``depth``, XCDR1 data.

    ``transient_local``: a late reader still gets the last ``depth`` samples (ROS 2's
    "latched" topics, e.g. ``/robot_description``)."""
    from cyclonedds.core import Policy, Qos
    from cyclonedds.util import duration

    reliability = (
        Policy.Reliability.Reliable(duration(milliseconds=100))
        if reliable
        else Policy.Reliability.BestEffort
    )
    return Qos(
        reliability,
        Policy.Durability.TransientLocal if transient_local else Policy.Durability.Volatile,
        Policy.History.KeepLast(depth),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )


def latest_only_qos():
    """Keep only the newest sample: a reader that falls behind sees the latest, not a queue."""
    return ros2_qos(1)
