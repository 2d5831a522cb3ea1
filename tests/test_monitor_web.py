"""The monitor's web page in a real headless Chromium (Debian's package, installed by the
fixture when missing): it renders the live state it polls, highlights the closest pair and
raises the alarm, and a screenshot shows it."""

from __future__ import annotations

import re
import time

import pytest
from test_monitor import running_monitor, state

from apfd.monitor import headless, synthetic
from apfd.sim.stack import free_udp_port


@pytest.fixture(scope="module")
def chromium() -> str:
    try:
        return headless.ensure_chromium()
    except headless.ChromiumUnavailable as exc:
        pytest.skip(f"no headless Chromium: {exc}")


@pytest.mark.slow
def test_page_in_headless_chromium(chromium, tmp_path):
    import matplotlib.image

    port = free_udp_port()
    feeder = synthetic.Feeder(port, duration_s=60.0)
    try:
        with running_monitor("--no-key", "--port", str(port)) as (proc, url):
            feeder.start()
            deadline = time.monotonic() + 20
            while len(state(url)["vehicles"]) < 4:
                assert time.monotonic() < deadline, "the monitor did not hear the four vehicles"
                time.sleep(0.2)
            while not state(url)["alarm"]:
                assert time.monotonic() < deadline, "no alarm though a pair flies 10 m apart"
                time.sleep(0.2)
            dom = headless.dump_dom(chromium, url, wait_ms=2500)
            png = headless.screenshot(chromium, url, tmp_path / "monitor.png")
            assert state(url)["alarm"]
    finally:
        feeder.stop()
    # the script ran, re-rendered from state.json more than once, and drew what it got
    renders = int(re.search(r'data-renders="(\d+)"', dom).group(1))
    assert renders >= 2, "the page did not poll state.json"
    assert sorted(map(int, re.findall(r'<tr[^>]*data-id="(\d+)"', dom))) == [1, 2, 3, 4]
    assert re.search(r'<tr class="alarm" data-pair="1-2">', dom), "closest pair not flagged"
    assert re.search(r'id="status" class="alarm">ALARM 1-2 [\d.]+ m &lt; 15 m', dom)
    img = matplotlib.image.imread(png)
    assert img.shape[0] >= 700 and img.shape[1] >= 1200
    rgb = (img[..., :3] * 255).round()
    red = ((abs(rgb[..., 0] - 0xD6) < 8) & (abs(rgb[..., 1] - 0x28) < 8) & (abs(rgb[..., 2] - 0x28) < 8)).sum()
    assert red > 200, "no alarm red in the screenshot"
    assert len({tuple(p) for p in rgb.reshape(-1, 3)[::97]}) > 20, "the screenshot is blank"
