"""Headless Chromium for the monitor page's test and its screenshot in docs/operator.md.

:func:`ensure_chromium` finds Debian's ``chromium`` and, when it is missing and we may
(root, apt-get present), installs it from the distribution's packages, so a fresh machine
needs nothing beyond the project's own files. Every run gets a fresh profile directory and
the flags that keep the browser off the network (no QUIC, no background networking, no
component updates, no sync): it only ever loads the page on 127.0.0.1.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from apfd.sim import children

CANDIDATES = ("chromium", "chromium-browser", "google-chrome")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--hide-scrollbars", "--disable-dev-shm-usage")
INSTALL_TIMEOUT_S = 900.0


class ChromiumUnavailable(RuntimeError):
    """No Chromium, and it cannot be installed here (the reason says why)."""


def find_chromium() -> str | None:
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


def ensure_chromium() -> str:
    """The path of a Chromium binary, installing Debian's ``chromium`` if it is missing."""
    found = find_chromium()
    if found:
        return found
    if shutil.which("apt-get") is None:
        raise ChromiumUnavailable("chromium is not installed and there is no apt-get to install it "
                                  "(install Chromium from your distribution)")
    if os.geteuid() != 0:
        raise ChromiumUnavailable("chromium is not installed and installing it needs root: "
                                  "run `sudo apt-get install chromium` once")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    steps = (["apt-get", "install", "-y", "-q", "--no-install-recommends", "chromium"],)
    for attempt in range(2):
        for cmd in steps:
            res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=INSTALL_TIMEOUT_S)
            if res.returncode != 0:
                break
        found = find_chromium()
        if found:
            return found
        steps = (["apt-get", "update", "-q"], steps[-1])  # a fresh machine may have no package lists yet
    tail = (res.stderr or res.stdout).strip().splitlines()[-1:] or ["no output"]
    raise ChromiumUnavailable(f"apt-get install chromium failed ({res.returncode}): {tail[0]}")


def _run(chromium: str, args: list[str], timeout_s: float) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory(prefix="apfd-chromium-") as profile:
        cmd = [chromium, *FLAGS, f"--user-data-dir={profile}", *args]
        # A new session: on a timeout the whole browser (its helpers too) is killed.
        proc = children.popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
        try:
            out, err = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, 9)
            proc.communicate()
            raise
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, 9)
                proc.wait()
        return subprocess.CompletedProcess(cmd, proc.returncode, out.decode("utf-8", "replace"),
                                           err.decode("utf-8", "replace"))


def dump_dom(chromium: str, url: str, wait_ms: int = 3000, timeout_s: float = 60.0) -> str:
    """The page's DOM after its scripts ran for ``wait_ms`` (virtual time)."""
    res = _run(chromium, [f"--virtual-time-budget={wait_ms}", "--dump-dom", url], timeout_s)
    if res.returncode != 0:
        raise RuntimeError(f"chromium --dump-dom failed ({res.returncode}): {res.stderr[-500:]}")
    return res.stdout


def screenshot(chromium: str, url: str, png: Path, size: tuple[int, int] = (1360, 860),
               wait_ms: int = 3000, timeout_s: float = 60.0) -> Path:
    png = Path(png).resolve()
    res = _run(chromium, [f"--window-size={size[0]},{size[1]}", f"--virtual-time-budget={wait_ms}",
                          f"--screenshot={png}", url], timeout_s)
    if res.returncode != 0 or not png.is_file():
        raise RuntimeError(f"chromium --screenshot failed ({res.returncode}): {res.stderr[-500:]}")
    return png
