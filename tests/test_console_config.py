"""The console's configuration, its binding rules and ``rehabpm console --init``."""

from __future__ import annotations

import os
import re
import stat
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from typer.testing import CliRunner

from rehabpm.cli import app
from rehabpm.console.config import (
    ConsoleConfig,
    ConsoleConfigError,
    TlsConfig,
    check_binding,
    is_loopback,
    load_config,
)
from rehabpm.console.security import session_secret
from rehabpm.sessions.accounts import authenticate
from rehabpm.sessions.db import open_database


def test_loopback_addresses_are_told_from_the_others():
    assert all(is_loopback(h) for h in ("127.0.0.1", "127.1.2.3", "::1", "[::1]", "localhost"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "192.168.1.20", "::", "example.org"))


def test_a_non_loopback_address_needs_allow_remote_and_tls(tmp_path):
    check_binding("127.0.0.1", ConsoleConfig())
    with pytest.raises(ConsoleConfigError, match="allow_remote = true"):
        check_binding("0.0.0.0", ConsoleConfig())
    with pytest.raises(ConsoleConfigError, match=r"needs \[tls\]"):
        check_binding("0.0.0.0", ConsoleConfig(allow_remote=True))
    tls = TlsConfig(certfile=tmp_path / "c.pem", keyfile=tmp_path / "k.pem")
    with pytest.raises(ConsoleConfigError, match=r"tls\.certfile: .*no such file"):
        check_binding("0.0.0.0", ConsoleConfig(allow_remote=True, tls=tls))
    (tmp_path / "c.pem").write_text("x")
    (tmp_path / "k.pem").write_text("x")
    check_binding("0.0.0.0", ConsoleConfig(allow_remote=True, tls=tls))
    # Without allow_remote, TLS alone does not open the door.
    with pytest.raises(ConsoleConfigError, match="allow_remote"):
        check_binding("0.0.0.0", ConsoleConfig(tls=tls))


def test_the_config_file_is_validated_and_names_the_key(tmp_path):
    path = tmp_path / "console.toml"
    path.write_text('host = "0.0.0.0"\nport = 8443\nallow_remote = true\n'
                    '[tls]\ncertfile = "c.pem"\nkeyfile = "k.pem"\n')  # fmt: skip
    config = load_config(path)
    assert (config.host, config.port, config.allow_remote, config.secure) == (
        "0.0.0.0", 8443, True, True,
    )  # fmt: skip
    assert config.tls.certfile == tmp_path / "c.pem"  # relative to the file
    path.write_text("port = 99999\n")
    with pytest.raises(ConsoleConfigError, match=r"port: .*less than or equal to 65535"):
        load_config(path)
    path.write_text("prot = 80\n")
    with pytest.raises(ConsoleConfigError, match="prot: Extra inputs"):
        load_config(path)
    with pytest.raises(ConsoleConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    assert load_config(None) == ConsoleConfig()


def test_the_cookie_key_is_made_once_and_readable_by_its_owner_only(tmp_path):
    key = session_secret(tmp_path / "data")
    mode = stat.S_IMODE(os.stat(tmp_path / "data" / "console_secret").st_mode)
    assert mode == 0o600
    assert len(key) >= 48
    assert session_secret(tmp_path / "data") == key


def test_console_init_creates_the_engineer_and_prints_its_one_time_password(tmp_path):
    db_path = tmp_path / "clinic.db"
    runner = CliRunner()
    first = runner.invoke(app, ["console", "--init", "--db", str(db_path)])
    assert first.exit_code == 0, first.output
    found = dict(re.findall(r"^\s*(username|password): (\S+)$", first.output, re.MULTILINE))
    assert found["username"] == "engineer"
    password = found["password"]
    with open_database(db_path, create=False) as db:
        account = authenticate(db, "engineer", password)
        assert account is not None and account.role == "engineer"
        assert account.must_change_password
    again = runner.invoke(app, ["console", "--init", "--db", str(db_path)])
    assert again.exit_code == 0
    assert "accounts exist already" in again.output and "password:" not in again.output


def test_console_refuses_a_non_loopback_host_without_a_configuration(tmp_path):
    # As a user runs it: a process, its exit code and its one error line.
    done = subprocess.run(
        [sys.executable, "-m", "rehabpm.cli", "console", "--db", str(tmp_path / "x.db"),
         "--host", "0.0.0.0", "--port", "8999"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2, done.stdout + done.stderr
    assert done.stderr.startswith("error: --host 0.0.0.0: not a loopback address")
    assert not (tmp_path / "x.db").exists()  # refused before anything was made
    config = tmp_path / "remote.toml"
    config.write_text("allow_remote = true\n")
    refused = CliRunner().invoke(app, ["console", "--db", str(tmp_path / "x.db"), "--host",
                                       "192.168.1.20", "--config", str(config)])  # fmt: skip
    assert refused.exit_code == 2
    assert "allow_remote needs [tls] certfile and keyfile" in refused.output


def test_the_idle_time_is_configured_and_bounded(tmp_path):
    assert (ConsoleConfig().idle_timeout_s, ConsoleConfig().session_lifetime_s) == (1800.0, 28800.0)
    path = tmp_path / "console.toml"
    path.write_text("idle_timeout_s = 600\n")
    assert load_config(path).idle_timeout_s == 600.0
    path.write_text("idle_timeout_s = 10\n")
    with pytest.raises(ConsoleConfigError, match=r"idle_timeout_s: .*greater than or equal to 60"):
        load_config(path)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_the_database_and_its_folders_are_for_their_owner_only(tmp_path):
    # A database made before the rule (the umask of most users: 022), with a run's folder.
    db_path = tmp_path / "clinic.db"
    old_umask = os.umask(0o022)
    try:
        with open_database(db_path) as db:
            data_dir = db.data_dir
            run = data_dir / db.new_folder("session_000001")
            (run / "summary.json").write_text("{}")
    finally:
        os.umask(old_umask)
    assert (_mode(db_path), _mode(data_dir), _mode(run / "summary.json")) == (0o644, 0o755, 0o644)
    port = _free_port()
    log = tmp_path / "console.log"
    with log.open("wb") as out:
        served = subprocess.Popen(
            [sys.executable, "-m", "rehabpm.cli", "console", "--db", str(db_path), "--port",
             str(port)], stdout=out, stderr=subprocess.STDOUT,
        )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while True:
            assert served.poll() is None, log.read_text()
            try:
                if httpx.get(f"http://127.0.0.1:{port}/login", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, log.read_text()
            time.sleep(0.1)
        wal = db_path.with_name(db_path.name + "-wal")
        assert wal.is_file()  # the console holds the database open
        found = {path.name: _mode(path) for path in (db_path, wal, data_dir, run,
                                                      run / "summary.json")}  # fmt: skip
        assert found == {"clinic.db": 0o600, "clinic.db-wal": 0o600, "clinic_data": 0o700,
                         "session_000001": 0o700, "summary.json": 0o600}  # fmt: skip
        # What the console makes from now on (runs, reports) and its runners: the same.
        umask = re.search(r"^Umask:\s+(\d+)$", Path(f"/proc/{served.pid}/status").read_text(),
                          re.MULTILINE)  # fmt: skip
        assert umask is not None and int(umask.group(1), 8) == 0o077
    finally:
        served.terminate()
        served.wait(timeout=30)


def test_console_init_makes_a_new_database_for_its_owner_only(tmp_path):
    db_path = tmp_path / "new.db"
    done = subprocess.run(
        [sys.executable, "-m", "rehabpm.cli", "console", "--init", "--db", str(db_path)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    assert _mode(db_path) == 0o600
    assert _mode(tmp_path / "new_data") == 0o700
    with open_database(db_path, create=False) as db:  # SQLite gives the WAL the file's mode
        db.engine.connect().close()
        assert _mode(db_path.with_name("new.db-wal")) == 0o600


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
