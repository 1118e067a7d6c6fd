"""The served inspector: log discovery, and the real CLI driven from Debian's Chromium."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from playwright.sync_api import expect, sync_playwright

from model.data.log import find_logs
from model.errors import UserError
from tests.conftest import CHROMIUM, CHROMIUM_ARGS, demo_logs, free_port, wait_for_port

REPO = Path(__file__).resolve().parents[1]
SAMPLE_LOGS = REPO / "sample_logs"


@pytest.fixture(params=["tiny", "sample_logs"])
def inspector_url(request, tiny_log, tmp_path):
    """URL and last frame position of ``priorlens inspect`` serving a log from a subprocess
    (the tiny log, or the sample logs that ``make demo`` opens), stopped afterwards."""
    if request.param == "tiny":
        target, last = tiny_log, 2
    else:
        target, last = demo_logs(), 29
        assert target[0].parent == SAMPLE_LOGS and len(target) == 3
    port = free_port()
    log = tmp_path / "inspector.out"
    targets = [str(t) for t in (target if isinstance(target, list) else [target])]
    cmd = [sys.executable, "-m", "inspector.cli", "inspect", *targets, "--host", "127.0.0.1", "--port", str(port)]
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    try:
        wait_for_port(proc, port, log)
        yield f"http://127.0.0.1:{port}", last
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_find_logs_takes_log_folders_and_folders_of_logs(tiny_log):
    other = shutil.copytree(tiny_log, tiny_log.parent / "other")
    shutil.copytree(tiny_log, tiny_log.parent / ".other.x1.staging")  # a LogWriter's unfinished log
    assert find_logs([str(tiny_log.parent)]) == [other, tiny_log]  # sorted by name
    assert find_logs([str(tiny_log), str(other)]) == [tiny_log, other]


def test_find_logs_rejects_a_folder_without_logs_in_one_line(tmp_path):
    with pytest.raises(UserError, match="no log found") as e:
        find_logs([str(tmp_path)])
    assert "\n" not in str(e.value)
    with pytest.raises(UserError, match="no such folder"):
        find_logs([str(tmp_path / "missing")])


@pytest.mark.browser
@pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's /usr/bin/chromium is not installed")
def test_frame_slider_moves_the_server_to_the_next_frame(inspector_url):
    url, last = inspector_url
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page()
            page.goto(url)
            # The info panel is written by the server: seeing it change proves the server moved.
            expect(page.get_by_text(re.compile(rf"Frame 0 / {last} · index 0 · t = 0\.00 s"))).to_be_visible(
                timeout=20_000
            )
            # viser labels the slider's root element; its thumb carries the slider role.
            slider_id = page.locator("label", has_text=re.compile(r"^Frame$")).get_attribute("for")
            thumb = page.locator(f'[id="{slider_id}"] [role="slider"]')
            thumb.focus()
            thumb.press("ArrowRight")
            expect(thumb).to_have_attribute("aria-valuenow", "1")
            expect(page.get_by_text(re.compile(rf"Frame 1 / {last} · index 1 · t = 0\.50 s"))).to_be_visible(
                timeout=10_000
            )
        finally:
            browser.close()


def test_a_bad_log_among_good_ones_is_reported_and_skipped(tiny_log):
    from inspector.server import open_logs_tolerantly

    bad = shutil.copytree(tiny_log, tiny_log.parent / "broken")
    (bad / "manifest.json").write_text("{not json")
    logs, names, errors = open_logs_tolerantly([str(tiny_log.parent)])
    assert names == ["tiny"] and len(logs) == 1
    assert len(errors) == 1 and "broken" in errors[0] and "\n" not in errors[0]


def test_the_server_binds_loopback_unless_told_and_warns_when_told(tiny_log, capsys):
    from inspector.server import is_loopback, serve

    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4")
    server = serve([str(tiny_log)], None, host="127.0.0.1", port=free_port(), block=False)
    server.stop()
    assert "warning" not in capsys.readouterr().err
    server = serve([str(tiny_log)], None, host="0.0.0.0", port=free_port(), block=False)
    server.stop()
    assert "priorlens: warning: serving on 0.0.0.0" in capsys.readouterr().err


def test_a_log_name_from_the_browser_is_never_a_path(tiny_log):
    from inspector.app import ClientView

    view = ClientView.__new__(ClientView)  # only the name lookup, no tab
    calls = []
    view.shared = type("S", (), {"names": ["tiny", "other"]})()
    view.set_log = calls.append
    for name in ("../../etc", "/etc/passwd", str(tiny_log), "tiny/.."):
        view.set_log_by_name(name)
    view.set_log_by_name("other")
    assert calls == [1]


def test_a_port_in_use_or_out_of_range_and_a_bad_host_are_one_line(tiny_log, capsys):
    import socket

    from inspector.cli import main
    from inspector.server import serve

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["inspect", str(tiny_log), "--no-model", "--port", str(port)]) == 2
        assert f"--port: {port} is in use on 127.0.0.1" in capsys.readouterr().err
    for flags, message in (
        (["--port", "70000"], "--port: expected 0 to 65535"),
        (["--port", "-1"], "--port: expected 0 to 65535"),
        (["--host", ""], "--host: expected an address"),
        (["--host", "nonexistent.invalid"], "is not an address of this machine"),
    ):
        assert main(["inspect", str(tiny_log), "--no-model", *flags]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1
    server = serve([str(tiny_log)], None, host="127.0.0.1", port=0, block=False)  # 0: any free port
    try:
        assert server.get_port() > 0
    finally:
        server.stop()
