"""The console's configuration: where it listens, TLS, remote access, the login's times.

An optional TOML file (``rehabpm console --config FILE``)::

    host = "0.0.0.0"            # default 127.0.0.1
    port = 8443                 # default 8080
    allow_remote = true         # default false: only a loopback address may be bound
    session_lifetime_s = 28800  # a login lasts 8 h at most (default)
    idle_timeout_s = 1800       # and ends after 30 min without a request (default)

    [tls]
    certfile = "/etc/rehabpm/console.crt"
    keyfile = "/etc/rehabpm/console.key"

Binding to an address other than the loopback is refused unless the file says
``allow_remote = true`` *and* names a TLS certificate and key (then the console
serves HTTPS and its cookies are ``Secure``): a login's password and cookie
never cross a network in clear (:func:`check_binding`).
"""

from __future__ import annotations

import ipaddress
import tomllib
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from rehabpm.schema import validation_error_text

__all__ = [
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "ConsoleConfig",
    "ConsoleConfigError",
    "TlsConfig",
    "check_binding",
    "is_loopback",
    "load_config",
]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080


class ConsoleConfigError(ValueError):
    """A bad configuration file, or a binding it does not allow; the message says which."""


class TlsConfig(BaseModel):
    """The certificate and key the console serves HTTPS with (PEM files)."""

    model_config = ConfigDict(extra="forbid")
    certfile: Path
    keyfile: Path


class ConsoleConfig(BaseModel):
    """The console's settings (module docstring); every field has a safe default."""

    model_config = ConfigDict(extra="forbid")
    host: str = DEFAULT_HOST
    port: Annotated[int, Field(ge=1, le=65535)] = DEFAULT_PORT
    allow_remote: bool = False
    tls: TlsConfig | None = None
    session_lifetime_s: Annotated[float, Field(gt=0.0, le=7 * 24 * 3600.0)] = 8 * 3600.0
    """How long a login lasts at most, s (a working day; the signed cookie's age is checked
    against it too). A login whose run goes on does not end (docs/console.md)."""
    idle_timeout_s: Annotated[float, Field(ge=60.0, le=24 * 3600.0)] = 30 * 60.0
    """A login ends after this long without a request, s (30 min: a console left open in a
    treatment room is closed before the next patient's session; OWASP's 15-30 min for a
    low-risk application). Not while its run goes on."""

    @property
    def secure(self) -> bool:
        """HTTPS (and ``Secure`` cookies)."""
        return self.tls is not None


def load_config(path: str | Path | None) -> ConsoleConfig:
    """The configuration in ``path`` (TOML), or the defaults when ``path`` is None.

    Relative TLS paths are taken from the file's folder.

    Raises:
        ConsoleConfigError: the file is missing, not TOML, or holds an unknown key or a
            bad value (the message names the file and the key).
    """
    if path is None:
        return ConsoleConfig()
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConsoleConfigError(f"{path}: cannot read the configuration ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConsoleConfigError(f"{path}: not valid TOML ({exc})") from None
    try:
        config = ConsoleConfig.model_validate(raw)
    except ValidationError as exc:
        raise ConsoleConfigError(
            validation_error_text(path, exc, "console configuration")
        ) from None
    if config.tls is not None:
        base = path.resolve().parent
        config.tls = TlsConfig(
            certfile=base / config.tls.certfile, keyfile=base / config.tls.keyfile
        )
    return config


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (``127.0.0.0/8``, ``::1``) or ``localhost``."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to anything


def check_binding(host: str, config: ConsoleConfig) -> None:
    """Refuse to listen on ``host`` unless the configuration allows it.

    A loopback address is always allowed. Any other (``0.0.0.0``, a LAN address,
    a host name) needs ``allow_remote = true`` and a TLS certificate and key that exist.

    Raises:
        ConsoleConfigError: with what is missing.
    """
    if is_loopback(host):
        return
    if not config.allow_remote:
        raise ConsoleConfigError(
            f"--host {host}: not a loopback address; serving beyond this computer needs a "
            "configuration file (--config) with allow_remote = true and [tls] certfile and keyfile"
        )
    if config.tls is None:
        raise ConsoleConfigError(
            f"--host {host}: allow_remote needs [tls] certfile and keyfile in the configuration "
            "(a password must not cross the network in clear)"
        )
    for name in ("certfile", "keyfile"):
        file = getattr(config.tls, name)
        if not Path(file).is_file():
            raise ConsoleConfigError(f"tls.{name}: {file}: no such file")
