"""magvla review's server (magvla_data/review/server.py, cli/review.py): 127.0.0.1 only, the token on every
request, the Host checked, errors as one JSON line (a bug says it is one), the command's start and stop."""

from __future__ import annotations

import http.client
import json
import os
import signal
import subprocess
import sys
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from cli.main import main
from magvla_data.errors import BadInput
from magvla_data.review.server import COOKIE, HEADER, ReviewServer, ReviewServerConfig
from magvla_data.review.state import ReviewState
from tests.synthetic import synthetic_session

ROOT = Path(__file__).resolve().parents[2]


def _call(url: str, body: Any = None, headers: dict[str, str] | None = None) -> tuple[int, bytes, dict[str, str]]:
    data = None if body is None else (body if isinstance(body, bytes) else json.dumps(body).encode())
    request = urllib.request.Request(url, data=data, headers=headers or {}, method="POST" if data else "GET")
    try:
        with urllib.request.urlopen(request, timeout=30) as response:
            return response.status, response.read(), dict(response.headers)
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read(), dict(exc.headers)


@pytest.fixture
def served(tmp_path: Path):
    state = ReviewState([synthetic_session(tmp_path / "RAW", "AB")], check_in_background=False)
    with ReviewServer(state) as server:
        yield server


def test_every_request_needs_the_token_and_a_post_needs_it_in_the_header(served: ReviewServer) -> None:
    base = f"http://127.0.0.1:{served.port}"
    assert _call(f"{base}/api/episodes")[0] == 403
    assert _call(f"{base}/api/episodes?token=wrong-{served.token}")[0] == 403
    assert _call(f"{base}/api/episodes?token=%C3%A9{served.token[1:]}")[0] == 403  # not ASCII: refused, no bug
    status, body, _ = _call(f"{base}/api/episodes?token={served.token}")
    assert status == 200 and len(json.loads(body)["episodes"]) == 2
    status, page, headers = _call(served.url)
    assert status == 200 and b"magvla review" in page
    assert f"{COOKIE}={served.token}" in headers["Set-Cookie"] and "HttpOnly" in headers["Set-Cookie"]
    assert "SameSite=Strict" in headers["Set-Cookie"]
    cookie = {"Cookie": f"{COOKIE}={served.token}"}
    assert _call(f"{base}/api/episodes/0/0/frames/0", headers=cookie)[0] == 200  # an <img> sends the cookie
    decision = {"action": "reject", "reason": "cargo off the channel"}
    assert _call(f"{base}/api/episodes/0/0/decision", decision, cookie)[0] == 403  # a form elsewhere cannot post
    status, body, _ = _call(f"{base}/api/episodes/0/0/decision", decision, {HEADER: served.token})
    assert status == 200 and json.loads(body)["status"] == "rejected"


def test_the_static_files_stay_inside_their_folder(served: ReviewServer) -> None:
    base = f"http://127.0.0.1:{served.port}"
    assert _call(f"{base}/static/review.js?token={served.token}")[0] == 200
    for sneaky in ("/static/..%2fstate.py", "/static/%2e%2e/state.py", "/static/../../record/session.py"):
        status, body, _ = _call(f"{base}{sneaky}?token={served.token}")
        assert status in (403, 404) and b"ReviewState" not in body and b"class Session" not in body, sneaky


def test_a_page_elsewhere_that_calls_itself_127_0_0_1_is_refused(served: ReviewServer) -> None:
    status, body, _ = _call(served.url, headers={"Host": f"attacker.example:{served.port}"})
    assert status == 403 and b"answers on 127.0.0.1" in body


def test_it_listens_on_loopback_only_and_a_taken_port_is_one_line(served: ReviewServer) -> None:
    assert served.url.startswith(f"http://127.0.0.1:{served.port}/?token=")
    with pytest.raises(BadInput, match=rf"127.0.0.1:{served.port}: cannot listen there"):
        ReviewServer(served.state, ReviewServerConfig(port=served.port)).start()


def test_bad_requests_and_damage_answer_one_json_line(served: ReviewServer, tmp_path: Path) -> None:
    base, token = f"http://127.0.0.1:{served.port}", {HEADER: served.token}
    for path, why in (
        ("/api/episodes/x/0", "must be numbers"),
        ("/api/episodes/0/9", "no episode 9"),
        ("/api/episodes/0/0/frames/100000", "no frame 100000"),
    ):
        status, body, _ = _call(base + path, headers=token)
        assert status == 400 and why in json.loads(body)["error"], path
    status, body, _ = _call(f"{base}/api/episodes/0/0/decision", b"{not json", token)
    assert status == 400 and json.loads(body)["error"] == "a decision is a JSON object"
    path = tmp_path / "RAW" / "episode_000001.mcap"
    path.write_bytes(path.read_bytes()[:300])  # cut short before its first chunk ended
    status, body, _ = _call(f"{base}/api/episodes/0/1", headers=token)
    assert status == 400 and "episode_000001.mcap" in json.loads(body)["error"]


def test_a_bug_answers_500_saying_it_is_one(served: ReviewServer, monkeypatch: pytest.MonkeyPatch) -> None:
    def broken() -> None:
        raise KeyError("frame_s")

    monkeypatch.setattr(served.state, "rows", broken)
    status, body, _ = _call(f"http://127.0.0.1:{served.port}/api/episodes?token={served.token}")
    assert status == 500 and json.loads(body)["error"].startswith("a bug in magvla review (KeyError")


def test_the_command_refuses_what_it_cannot_serve(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["review", str(tmp_path / "nothing")]) == 2
    assert main(["review", str(synthetic_session(tmp_path / "RAW", "A")), "--port", "70000"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "no recording session here" in err[0] and "--port must be" in err[1]


def ctrl_c_as_in_a_terminal() -> None:
    """In the child, before it runs: SIGINT's default action (a process started in the background, as an xdist
    worker or a CI job may be, inherits SIGINT ignored, and Python then never raises KeyboardInterrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
def test_the_command_prints_its_url_serves_and_stops_on_ctrl_c(tmp_path: Path) -> None:
    raw = synthetic_session(tmp_path / "RAW", "A")
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONFAULTHANDLER="1")
    with open(tmp_path / "stderr.txt", "w+") as err:  # a file, not a pipe: the exit is the process's alone
        child = subprocess.Popen(
            [sys.executable, "-m", "cli.main", "review", str(raw), "--json"],
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
            env=env,
            preexec_fn=ctrl_c_as_in_a_terminal,
        )
        try:
            assert child.stdout is not None
            url = json.loads(child.stdout.readline())["url"]
            status, body, _ = _call(url.replace("/?", "/api/episodes?"))
            assert status == 200 and json.loads(body)["episodes"][0]["task"] == "A"
            # a connection kept open, as a browser's page keeps its polls: Ctrl-C does not wait for it
            parts = urllib.parse.urlsplit(url)
            browser = http.client.HTTPConnection(parts.hostname, parts.port, timeout=30)
            browser.request("GET", f"/api/version?{parts.query}")
            assert browser.getresponse().read() and browser.sock is not None
        finally:
            child.send_signal(signal.SIGINT)
            try:
                code = child.wait(timeout=30)
            except subprocess.TimeoutExpired:
                child.send_signal(signal.SIGABRT)  # PYTHONFAULTHANDLER: every thread's stack in stderr.txt
                child.wait(timeout=30)
                code = None
        err.seek(0)
        assert code == 0, err.read()[-4000:]
