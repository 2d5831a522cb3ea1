"""systemd/apfd.service: the keys the deployment relies on, and `systemd-analyze verify`.

The key checks parse the unit file and run everywhere; the verify tests need
systemd-analyze and are skipped (with the reason) on a machine without it.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from apfd.core.liveness import WatchdogGate

ROOT = Path(__file__).resolve().parent.parent
UNIT = ROOT / "systemd" / "apfd.service"
PI_CONFIG = ROOT / "configs" / "pi.yaml"
VERIFY = ROOT / "tools" / "verify-unit"

Unit = dict[str, dict[str, list[str]]]


def parse_unit(text: str) -> Unit:
    """systemd's unit syntax: [Section], Key=value (repeatable), # ; comments, \\ joins."""
    sections: Unit = {}
    current: dict[str, list[str]] | None = None
    pending = ""
    for raw in text.splitlines():
        line = pending + raw.strip()
        pending = ""
        if not line or line[0] in "#;":
            continue
        if line.endswith("\\"):
            pending = line[:-1].rstrip() + " "
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
            continue
        assert current is not None, f"key outside a section: {line!r}"
        key, sep, value = line.partition("=")
        assert sep, f"not Key=value: {line!r}"
        current.setdefault(key.strip(), []).append(value.strip())
    return sections


def seconds(value: str) -> float:
    """A systemd time span: '2', '2s', '500ms', '1min 30s'."""
    units = {"": 1.0, "s": 1.0, "sec": 1.0, "ms": 1e-3, "min": 60.0, "m": 60.0, "us": 1e-6}
    total = 0.0
    parts = re.findall(r"(\d+(?:\.\d+)?)\s*([a-z]*)", value)
    assert parts, f"not a time span: {value!r}"
    for number, unit in parts:
        total += float(number) * units[unit]
    return total


@pytest.fixture(scope="module")
def unit() -> Unit:
    return parse_unit(UNIT.read_text())


@pytest.fixture(scope="module")
def service(unit: Unit) -> dict[str, list[str]]:
    return unit["Service"]


def one(service: dict[str, list[str]], key: str) -> str:
    values = service.get(key)
    assert values, f"{key}= missing from {UNIT.name}"
    return values[-1]  # the last assignment wins, as in systemd


def words(service: dict[str, list[str]], key: str) -> list[str]:
    return " ".join(service.get(key, [])).split()


def test_parser_handles_repeats_comments_and_continuations() -> None:
    parsed = parse_unit("# c\n[S]\nA=1\n; c\nA=2\nB=x \\\n  y\n")
    assert parsed == {"S": {"A": ["1", "2"], "B": ["x y"]}}


def test_notify_type_and_access(service: dict[str, list[str]]) -> None:
    assert one(service, "Type") == "notify"
    assert one(service, "NotifyAccess") == "main"


def test_exec_start(service: dict[str, list[str]]) -> None:
    argv = one(service, "ExecStart").split()
    assert argv[0] == "/opt/apfd/venv/bin/apfd"
    assert argv[1:] == ["--config", "/etc/apfd/apfd.yaml"]


def test_watchdog_fits_the_daemon(service: dict[str, list[str]]) -> None:
    watchdog_s = seconds(one(service, "WatchdogSec"))
    # Below GUID_TIMEOUT-scale stale flight, above a few tick periods of jitter.
    assert 1.0 <= watchdog_s <= 3.0
    gate = WatchdogGate.for_loop(rate_hz=10, watchdog_s=watchdog_s)
    # systemd needs a ping at least every interval; the gate spaces them well inside it.
    assert gate.min_ping_interval_s <= watchdog_s / 2
    assert gate.max_lateness_s < watchdog_s


def test_restart_policy(unit: Unit, service: dict[str, list[str]]) -> None:
    assert one(service, "Restart") == "on-failure"
    assert seconds(one(service, "RestartSec")) > 0
    assert int(unit["Unit"]["StartLimitBurst"][-1]) >= 1
    assert seconds(one(service, "TimeoutStopSec")) > 0
    assert one(service, "KillMode") in ("mixed", "control-group")
    # A cold GPS start may take minutes before READY=1: no start timeout (see the unit).
    assert one(service, "TimeoutStartSec") == "infinity"


def test_dedicated_user_in_dialout(service: dict[str, list[str]]) -> None:
    assert one(service, "User") == "apfd"
    assert one(service, "Group") == "apfd"
    assert "dialout" in words(service, "SupplementaryGroups")


@pytest.mark.parametrize(
    ("key", "expected"),
    [
        ("NoNewPrivileges", "yes"),
        ("ProtectSystem", "strict"),
        ("ProtectHome", "yes"),
        ("PrivateTmp", "yes"),
        ("ProtectKernelTunables", "yes"),
        ("ProtectKernelModules", "yes"),
        ("ProtectControlGroups", "yes"),
        ("RestrictRealtime", "yes"),
        ("LockPersonality", "yes"),
        ("DevicePolicy", "closed"),
    ],
)
def test_hardening(service: dict[str, list[str]], key: str, expected: str) -> None:
    assert one(service, key) == expected


def test_no_capabilities(service: dict[str, list[str]]) -> None:
    assert service.get("CapabilityBoundingSet") == [""]


def test_syscall_filter(service: dict[str, list[str]]) -> None:
    assert "@system-service" in words(service, "SystemCallFilter")


def test_address_families(service: dict[str, list[str]]) -> None:
    families = set(words(service, "RestrictAddressFamilies"))
    assert {"AF_UNIX", "AF_INET", "AF_INET6"} <= families  # notify socket, UDP, beacons
    assert families <= {"AF_UNIX", "AF_INET", "AF_INET6", "AF_NETLINK"}
    assert not any(f.startswith("~") for f in families)  # an allow list, not a deny list


def test_serial_devices_allowed_by_driver_group(service: dict[str, list[str]]) -> None:
    rules = [rule.split() for rule in service.get("DeviceAllow", [])]
    allowed = {rule[0] for rule in rules}
    assert {"char-ttyAMA", "char-ttyS", "char-ttyUSB", "char-ttyACM"} <= allowed
    assert all(rule[1:] == ["rw"] for rule in rules)
    # /dev/serial0 is a symlink: a device rule on it would not match the real node.
    assert not any("serial0" in device for device in allowed)


def test_log_dir_from_pi_config_is_writable(service: dict[str, list[str]]) -> None:
    log_dir = yaml.safe_load(PI_CONFIG.read_text())["log"]["dir"]
    assert log_dir in words(service, "ReadWritePaths")
    # LogsDirectory=NAME is /var/log/NAME, created for User= at each start.
    assert f"/var/log/{one(service, 'LogsDirectory')}" == log_dir


def test_key_and_config_stay_read_only(service: dict[str, list[str]]) -> None:
    writable = words(service, "ReadWritePaths")
    assert not any(path == "/etc" or path.startswith("/etc/") for path in writable)


def test_installs_into_multi_user(unit: Unit) -> None:
    assert unit["Install"]["WantedBy"] == ["multi-user.target"]


needs_systemd_analyze = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed"
)


def _verify(path: Path) -> subprocess.CompletedProcess[str]:
    result = subprocess.run(
        [str(VERIFY), str(path)], capture_output=True, text=True, timeout=120
    )
    if result.returncode == 77:
        pytest.skip(f"verify-unit skipped: {result.stderr.strip()}")
    return result


@needs_systemd_analyze
def test_systemd_analyze_verify_passes() -> None:
    result = _verify(UNIT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "verified" in result.stdout


@needs_systemd_analyze
@pytest.mark.parametrize(
    ("pattern", "replacement"),
    [
        (r"^WatchdogSec=.*$", "WatchdogSec=two seconds"),  # unparsable value: a warning only
        (r"^Type=notify$", "Type=notifyy"),
        (r"^NoNewPrivileges=yes$", "NoNewPrivilege=yes"),  # misspelt key: a warning only
    ],
)
def test_verify_fails_on_warnings(tmp_path: Path, pattern: str, replacement: str) -> None:
    # systemd-analyze exits 0 on these; verify-unit must not.
    broken = tmp_path / "apfd.service"
    text, count = re.subn(pattern, replacement, UNIT.read_text(), flags=re.MULTILINE)
    assert count == 1
    broken.write_text(text)
    result = _verify(broken)
    assert result.returncode == 1, result.stdout + result.stderr
