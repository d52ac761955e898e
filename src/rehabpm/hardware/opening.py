"""Opening a real backend's cards: the Advantech cards on the PCI bus, CANopen drives on a
bus. The runner (``run.py``) and the bring-up (``rehabpm.commissioning``) both open them
here, and both refuse to unless the person at the robot confirmed it.

:class:`OpenedCards` holds the three card protocols, how to close them in the safe
order, and what the bring-up needs to know of the watchdog.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from rehabpm.hardware.backend import AdvantechSettings, CanopenSettings
from rehabpm.hardware.cards import AnalogOutput, DigitalIO, EncoderCounter

__all__ = ["OpenedCards", "open_advantech", "open_canopen"]

_NO_BITRATE = ("socketcan", "virtual", "udp_multicast")


@dataclass
class OpenedCards:
    """A real backend's cards, open.

    Attributes:
        description: the backend in words (``"advantech"``, ``"canopen on socketcan can0"``).
        close: every output safe (0 V or zero torque, brakes, disabled), then released.
        watchdog_relay: a toggling output feeds a watchdog relay (False: CANopen, whose
            watchdog is the controller's heartbeat).
        watchdog_timeout_s: the drives' consumer heartbeat time (CANopen); None: the
            relay's, which is the robot's ``cards.watchdog_timeout_s``.
        stop_heartbeat: CANopen: stops the controller's heartbeat (the watchdog step).
    """

    description: str
    encoder: EncoderCounter
    dac: AnalogOutput
    dio: DigitalIO
    close: Callable[[], None]
    watchdog_relay: bool = True
    watchdog_timeout_s: float | None = None
    stop_heartbeat: Callable[[], None] | None = None


def open_advantech(
    settings: AdvantechSettings, *, dac_range_v: tuple[float, float], decoding: object
) -> OpenedCards:
    """The PCI-1720 and PCI-1784 the settings name: through their registers (root,
    ``route = "ports"``), or through Advantech's DAQNavi (``route = "biodaq"``).

    Raises:
        ValueError: the ``comedi`` route (outputs only), or the cards are not on the PCI bus.
        CardError: (``biodaq``) DAQNavi is not installed, saying what to install.
    """
    from rehabpm.hardware.advantech.pci1720 import Pci1720Dac
    from rehabpm.hardware.advantech.pci1784 import Pci1784Counter, Pci1784DigitalIO
    from rehabpm.hardware.advantech.ports import DevPortIO, find_pci_cards
    from rehabpm.hardware.advantech.registers import (
        ADVANTECH_VENDOR_ID,
        PCI1720_DEVICE_ID,
        PCI1784_DEVICE_ID,
    )

    if settings.route == "biodaq":
        from rehabpm.hardware.advantech import biodaq

        cards = biodaq.open_cards(
            dac_device=settings.dac_device, counter_device=settings.counter_device,
            dac_range_v=dac_range_v, decoding=decoding,
        )  # fmt: skip
        return OpenedCards("advantech (DAQNavi)", cards.encoder, cards.dac, cards.dio, cards.close)
    if settings.route != "ports":
        raise ValueError(
            f"advantech: the {settings.route!r} route is not opened by the runner or the "
            'bring-up (route = "ports": the cards\' registers; "biodaq": DAQNavi)'
        )
    dacs = find_pci_cards(ADVANTECH_VENDOR_ID, PCI1720_DEVICE_ID)
    counters = find_pci_cards(ADVANTECH_VENDOR_ID, PCI1784_DEVICE_ID)
    if len(dacs) <= settings.dac_index or len(counters) <= settings.counter_index:
        raise ValueError(
            f"advantech: found {len(dacs)} PCI-1720 and {len(counters)} PCI-1784 on the PCI bus; "
            f"the deployment names PCI-1720 #{settings.dac_index} and "
            f"PCI-1784 #{settings.counter_index}"
        )
    dac_card, counter_card = dacs[settings.dac_index], counters[settings.counter_index]
    dac = Pci1720Dac(DevPortIO(dac_card.io_base, dac_card.io_size), range_v=dac_range_v)
    ports = DevPortIO(counter_card.io_base, counter_card.io_size)
    dio = Pci1784DigitalIO(ports)

    def close() -> None:
        import numpy as np

        try:
            dac.write(np.zeros(4))
        finally:
            dio.close()

    return OpenedCards("advantech", Pci1784Counter(ports, decoding=decoding), dac, dio, close)


def open_canopen(settings: CanopenSettings, *, sync_period_s: float) -> OpenedCards:
    """The CiA 402 drives on the bus the settings name, started (NMT, SDO, PDOs), disabled.

    Raises:
        ValueError: no bus named (``channel``: the emulated drives are the twin's).
    """
    from rehabpm.hardware.canopen.backend import CanopenDrives

    if settings.channel is None:
        raise ValueError("canopen: no channel: the emulated drives on the twin are not opened here")
    backend = CanopenDrives(
        tuple(settings.node_ids), channel=settings.channel, interface=settings.interface,
        # SocketCAN takes its bitrate from `ip link`; python-can's other buses here none.
        bitrate=None if settings.interface in _NO_BITRATE else settings.bitrate,
        sync_period_s=sync_period_s, heartbeat_s=settings.heartbeat_s,
    )  # fmt: skip
    try:
        backend.start()
    except BaseException:
        backend.stop_heartbeat()  # the drives never got a command: nothing to stop on them
        backend.network.disconnect()
        raise
    return OpenedCards(
        f"canopen on {settings.interface} {settings.channel}", backend.encoder, backend.dac,
        backend.dio, backend.close, watchdog_relay=False,
        watchdog_timeout_s=backend.consumer_timeout_s, stop_heartbeat=backend.stop_heartbeat,
    )  # fmt: skip
