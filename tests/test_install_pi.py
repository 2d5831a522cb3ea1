"""tools/install-pi in a staging root (APFD_ROOT / --root): what it creates, and that it
can be run again. The venv step needs the network and is shown only as a dry run here;
the live-system paths (useradd, chown, systemctl daemon-reload) run only as root on a Pi.
"""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import tempfile
from pathlib import Path

import pytest

from apfd import config as config_mod
from apfd.shell import keys
ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "tools" / "install-pi"
PI_CONFIG = ROOT / "configs" / "pi.yaml"
UNIT = ROOT / "systemd" / "apfd.service"


def install(*args: str, stage: Path | None = None, env: dict[str, str] | None = None,
            user: int | None = None) -> subprocess.CompletedProcess[str]:
    full_env = {k: v for k, v in os.environ.items() if not k.startswith("APFD_")}
    if stage is not None:
        full_env["APFD_ROOT"] = str(stage)
    full_env.update(env or {})
    if user is None:
        return subprocess.run(["bash", str(SCRIPT), *args], env=full_env, capture_output=True, text=True, timeout=60)
    # Run unprivileged: it then cannot touch the system, bug or not. That user may not be able
    # to read this checkout (a clone under a 0700 directory), so it runs a copy of what
    # install-pi reads, in a directory anyone can enter.
    with tempfile.TemporaryDirectory(prefix="apfd-install-pi-") as tmp:
        src = Path(tmp)
        src.chmod(0o755)
        for part in ("tools/install-pi", "configs/pi.yaml", "systemd", "docs"):
            (src / part).parent.mkdir(parents=True, exist_ok=True)
            copy = shutil.copytree if (ROOT / part).is_dir() else shutil.copy2
            copy(ROOT / part, src / part)
        argv = ["setpriv", f"--reuid={user}", f"--regid={user}", "--clear-groups", "bash", str(src / "tools/install-pi"),
                *args]
        return subprocess.run(argv, env=full_env, capture_output=True, text=True, timeout=60, cwd=src)


def ok(result: subprocess.CompletedProcess[str]) -> str:
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture
def stage(tmp_path: Path) -> Path:
    root = tmp_path / "root"
    root.mkdir()
    return root


def test_syntax_and_help() -> None:
    subprocess.run(["bash", "-n", str(SCRIPT)], check=True, timeout=10)
    assert os.access(SCRIPT, os.X_OK)
    out = ok(install("--help"))
    for documented in ("--key FILE", "--dry-run", "--root DIR", "armv7", "dialout", "swarm.key"):
        assert documented in out


def test_staging_install_creates_everything(stage: Path) -> None:
    out = ok(install("--skip-venv", stage=stage))

    config = stage / "etc/apfd/apfd.yaml"
    assert config.read_text() == PI_CONFIG.read_text()
    assert (stage / "etc/apfd/apfd.yaml.dist").read_text() == PI_CONFIG.read_text()
    assert mode(config) == 0o640
    assert mode(stage / "etc/apfd") == 0o750
    # The installed config is valid for the daemon.
    assert config_mod.load(config).log.dir == "/var/log/apfd"

    key = stage / "etc/apfd/swarm.key"
    assert mode(key) == 0o400
    text = key.read_text().strip()
    assert len(text) == 64 and int(text, 16) >= 0  # 32 random bytes as hex
    assert len(keys.read_key(str(key), key_id=1).secret) == 32  # the daemon's loader takes it
    assert "fingerprint" in out

    log_dir = stage / "var/log/apfd"
    assert log_dir.is_dir() and mode(log_dir) == 0o750

    unit = stage / "etc/systemd/system/apfd.service"
    assert unit.read_text() == UNIT.read_text()
    assert mode(unit) == 0o644
    if shutil.which("systemctl"):
        wants = stage / "etc/systemd/system/multi-user.target.wants/apfd.service"
        assert wants.is_symlink()
        assert os.readlink(wants) == "/etc/systemd/system/apfd.service"

    assert (stage / "opt/apfd/doc").is_dir()
    # Nothing of the live system was attempted.
    assert "skipped creating system user" in out
    commands = [line for line in out.splitlines() if line.startswith("+ ")]
    assert commands, out
    for live_only in ("useradd", "usermod", "chown", "daemon-reload", " -o "):
        assert not any(live_only in command for command in commands), live_only


def test_two_drones_get_different_keys_unless_shared(tmp_path: Path) -> None:
    first, second = tmp_path / "a", tmp_path / "b"
    first.mkdir(), second.mkdir()
    ok(install("--skip-venv", stage=first))
    ok(install("--skip-venv", stage=second))
    assert (first / "etc/apfd/swarm.key").read_bytes() != (second / "etc/apfd/swarm.key").read_bytes()

    # The documented way to share: --key with the first drone's key.
    third = tmp_path / "c"
    third.mkdir()
    ok(install("--skip-venv", "--key", str(first / "etc/apfd/swarm.key"), stage=third))
    assert (third / "etc/apfd/swarm.key").read_bytes() == (first / "etc/apfd/swarm.key").read_bytes()
    assert mode(third / "etc/apfd/swarm.key") == 0o400


def test_second_run_keeps_config_and_key(stage: Path) -> None:
    ok(install("--skip-venv", stage=stage))
    config = stage / "etc/apfd/apfd.yaml"
    key = stage / "etc/apfd/swarm.key"
    config.chmod(0o640)
    edited = config.read_text().replace("  id: 1\n", "  id: 7\n")
    assert edited != config.read_text()
    config.write_text(edited)
    key_before = key.read_bytes()

    out = ok(install("--skip-venv", stage=stage))
    assert config.read_text() == edited
    assert key.read_bytes() == key_before
    assert "kept existing" in out and "kept existing swarm key" in out
    assert (stage / "etc/apfd/apfd.yaml.dist").read_text() == PI_CONFIG.read_text()


def test_key_option_replaces_a_different_key(stage: Path, tmp_path: Path) -> None:
    ok(install("--skip-venv", stage=stage))
    shared = tmp_path / "shared.key"
    shared.write_bytes(os.urandom(32))  # raw bytes are accepted too
    out = ok(install("--skip-venv", "--key", str(shared), stage=stage))
    assert "replacing" in out
    assert (stage / "etc/apfd/swarm.key").read_bytes() == shared.read_bytes()
    out = ok(install("--skip-venv", "--key", str(shared), stage=stage))
    assert "already is" in out


@pytest.mark.parametrize("content", [b"", b"short", b"ab" * 15])  # 15 hex bytes < 16
def test_short_key_is_refused_before_anything_is_written(stage: Path, tmp_path: Path,
                                                          content: bytes) -> None:
    bad = tmp_path / "bad.key"
    bad.write_bytes(content)
    result = install("--skip-venv", "--key", str(bad), stage=stage)
    assert result.returncode == 2
    assert "at least 16" in result.stderr
    assert list(stage.iterdir()) == []


def test_missing_key_file_is_refused(stage: Path, tmp_path: Path) -> None:
    result = install("--skip-venv", "--key", str(tmp_path / "nope"), stage=stage)
    assert result.returncode == 2 and "not a readable file" in result.stderr


def test_dry_run_changes_nothing_and_shows_every_step(stage: Path) -> None:
    out = ok(install("--dry-run", stage=stage))
    assert list(stage.iterdir()) == []
    for step in ("-m venv", "pip install", "apfd.yaml", "swarm.key", "/var/log/apfd",
                 "apfd.service", "enable"):
        assert step in out, step
    assert "nothing was changed" in out


@pytest.mark.skipif(shutil.which("setpriv") is None, reason="setpriv not installed")
def test_dry_run_of_a_live_install_as_unprivileged_user() -> None:
    # What `sudo tools/install-pi` would do on a Pi, shown without root and without a
    # staging root. Run as nobody, so that even a bug could not change this machine.
    user = 65534 if os.geteuid() == 0 else None
    out = ok(install("--dry-run", "--skip-venv", user=user))
    assert "install -o apfd -g apfd -m 0750 -d /var/log/apfd" in out
    assert "chown apfd:apfd /etc/apfd/swarm.key" in out
    assert "/etc/systemd/system/apfd.service" in out
    if subprocess.run(["id", "apfd"], capture_output=True).returncode != 0:
        assert "useradd --system" in out and "--groups dialout" in out


@pytest.mark.skipif(shutil.which("setpriv") is None, reason="setpriv not installed")
def test_live_install_needs_root() -> None:
    if os.geteuid() != 0:
        result = install("--skip-venv")
    else:
        result = install("--skip-venv", user=65534)
    assert result.returncode == 2
    assert "must be run as root" in result.stderr


@pytest.mark.parametrize(
    ("arch", "bits", "message"),
    [
        ("armv7l", "32", "32-bit ARM"),
        ("armv6l", "32", "32-bit ARM"),
        ("aarch64", "32", "32-bit userland"),  # 64-bit kernel, 32-bit Raspberry Pi OS
        ("riscv64", "64", "unsupported architecture"),
    ],
)
def test_refuses_platforms_without_mavsdk_wheels(stage: Path, arch: str, bits: str,
                                                 message: str) -> None:
    result = install("--skip-venv", stage=stage,
                     env={"APFD_ARCH": arch, "APFD_USERLAND_BITS": bits})
    assert result.returncode == 2
    assert message in result.stderr
    assert "64-bit" in result.stderr or "aarch64" in result.stderr
    assert list(stage.iterdir()) == []


def test_accepts_64_bit_pi(stage: Path) -> None:
    out = ok(install("--skip-venv", stage=stage,
                     env={"APFD_ARCH": "aarch64", "APFD_USERLAND_BITS": "64"}))
    assert "aarch64, 64-bit userland: ok" in out


def test_root_option_equals_env(tmp_path: Path) -> None:
    stage = tmp_path / "r"
    stage.mkdir()
    ok(install("--skip-venv", "--root", str(stage)))
    assert (stage / "etc/apfd/apfd.yaml").is_file()


def test_bad_arguments(stage: Path) -> None:
    assert install("--frobnicate", stage=stage).returncode == 2
    result = install("--root", "relative/dir")
    assert result.returncode == 2 and "absolute" in result.stderr


def test_paths_agree_with_unit_and_config() -> None:
    script = SCRIPT.read_text()
    unit = UNIT.read_text()
    assert "LOG_DIR=/var/log/apfd" in script
    assert "ReadWritePaths=/var/log/apfd" in unit
    assert "key_file: /etc/apfd/swarm.key" in PI_CONFIG.read_text()
    assert "ExecStart=/opt/apfd/venv/bin/apfd --config /etc/apfd/apfd.yaml" in unit
    assert "VENV_DIR=$OPT_DIR/venv" in script and "OPT_DIR=/opt/apfd" in script
