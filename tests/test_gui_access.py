"""Issue 20: foreign origins refused, a token beyond loopback, files only in their folder.

Real viser servers (through :func:`app.gui.access.start_viser`) and real
websocket clients (the ``websockets`` package), as a web page or an attacker
on the network would connect.
"""

from __future__ import annotations

import os
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from gui_harness import collect_and_train
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from app.cli import main
from app.gui.access import AccessPolicy, start_viser
from app.gui.browser import free_port
from app.gui.files import MODEL_SUFFIXES, FileRefused, FilesFolder
from app.gui.wsclient import camera_message, subprotocol


@pytest.fixture
def serve() -> Iterator[Any]:
    """``serve(policy)`` -> a started viser server on a free loopback port."""
    servers: list[Any] = []

    def _start(policy: AccessPolicy) -> Any:
        server = start_viser("127.0.0.1", free_port(), policy)
        server.gui.add_markdown("scene data: 42")
        servers.append(server)
        return server

    yield _start
    for s in servers:
        s.stop()


def _session(url: str, **kwargs: Any) -> bytes:
    """Open a viser websocket as a page does; return the first message the server sends."""
    with connect(url, subprotocols=[subprotocol()], max_size=None, open_timeout=10, **kwargs) as ws:  # type: ignore[list-item]
        ws.send(camera_message())
        msg = ws.recv(timeout=10)
        return msg if isinstance(msg, bytes) else msg.encode()


def _refused(url: str, **kwargs: Any) -> int:
    """The HTTP status of a refused handshake (fails the test if it was accepted)."""
    with pytest.raises(InvalidStatus) as info:
        _session(url, **kwargs)
    return int(info.value.response.status_code)


def test_a_foreign_origin_is_refused_and_the_own_origin_works(serve: Any) -> None:
    server = serve(AccessPolicy.for_host("127.0.0.1"))
    port = server.get_port()
    url = f"ws://127.0.0.1:{port}"
    assert _refused(url, origin="https://evil.example") == 403
    assert _refused(url, origin=f"http://127.0.0.1:{port + 1}") == 403  # another local port
    assert _refused(url, origin="null") == 403  # a sandboxed page or a file:// page
    for own in (f"http://127.0.0.1:{port}", f"http://localhost:{port}"):
        assert _session(url, origin=own), own
    assert _session(url)  # no Origin: not a web page (a script, the benchmark's client)
    # The page request of a foreign origin is refused too; the own page is served.
    req = urllib.request.Request(
        f"http://127.0.0.1:{port}/", headers={"Origin": "https://evil.example"}
    )
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(req, timeout=10)
    assert info.value.code == 403
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
        assert b"<html" in r.read().lower()


def test_dns_rebinding_without_a_token_is_refused(serve: Any) -> None:
    # A page on evil.example whose name now resolves to 127.0.0.1 is same-origin with
    # itself; the Host header it sends gives it away.
    import socket

    server = serve(AccessPolicy.for_host("127.0.0.1"))
    port = server.get_port()
    sock = socket.create_connection(("127.0.0.1", port))
    status = _refused(f"ws://evil.example:{port}", origin=f"http://evil.example:{port}", sock=sock)
    assert status == 403


def test_allow_origin_lets_one_embedding_page_in(serve: Any) -> None:
    server = serve(AccessPolicy.for_host("127.0.0.1", allow_origins=("https://lab.example",)))
    url = f"ws://127.0.0.1:{server.get_port()}"
    assert _session(url, origin="https://lab.example")
    assert _refused(url, origin="https://other.example") == 403


def test_beyond_loopback_a_token_is_required(serve: Any) -> None:
    # The policy of `--host 0.0.0.0`, on a server bound to loopback for the test.
    policy = AccessPolicy.for_host("0.0.0.0")
    assert policy.token and len(policy.token) >= 24
    server = serve(policy)
    port = server.get_port()
    assert policy.url("0.0.0.0", port) == f"http://0.0.0.0:{port}/?token={policy.token}"
    base = f"ws://127.0.0.1:{port}"
    assert _refused(base) == 403
    assert _refused(f"{base}/?token=wrong") == 403
    assert _refused(base, origin="https://evil.example", additional_headers={}) == 403
    assert _session(f"{base}/?token={policy.token}")
    # A browser: the page URL carries the token, the websocket (whose URL viser's client
    # builds without the query string) carries the cookie the page request set.
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10)
    assert info.value.code == 403
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/?token={policy.token}", timeout=10) as r:
        cookie = r.headers["Set-Cookie"]
    assert cookie.startswith(f"eigenservo_token_{port}={policy.token};")
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie
    jar = cookie.split(";")[0]
    origin = f"http://127.0.0.1:{port}"
    assert _session(base, origin=origin, additional_headers={"Cookie": jar})
    assert _refused(base, origin=origin, additional_headers={"Cookie": jar + "x"}) == 403


def test_a_token_on_loopback_is_checked_and_no_token_is_open(serve: Any) -> None:
    server = serve(AccessPolicy.for_host("127.0.0.1", token="s3cret"))
    base = f"ws://127.0.0.1:{server.get_port()}"
    assert _refused(base) == 403
    assert _session(f"{base}/?token=s3cret")
    open_policy = AccessPolicy.for_host("0.0.0.0", no_token=True)
    assert open_policy.token is None
    server2 = serve(open_policy)
    assert _session(f"ws://127.0.0.1:{server2.get_port()}")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["serve", "--token", "x", "--no-token"], "cannot be used together"),
        (["serve", "--allow-origin", "evil.example"], "is not an origin"),
        (["serve", "--model", "../x.npz"], "is a path"),
        (["serve", "--model", "model.txt"], "must end in .npz"),
    ],
)
def test_bad_access_arguments_exit_2_with_one_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


# --------------------------------------------------------------------------- files
def test_the_folder_takes_names_only(tmp_path: Path) -> None:
    folder = FilesFolder.at(tmp_path / "files")
    assert folder.path_for("a.npz", suffixes=MODEL_SUFFIXES) == folder.root / "a.npz"
    for bad in (
        "../x.npz",
        "/tmp/x.npz",
        "sub/x.npz",
        "..\\x.npz",
        "..",
        ".x.npz",
        "x.txt",
        "",
        "x\n.npz",
    ):
        with pytest.raises(FileRefused):
            folder.path_for(bad, suffixes=MODEL_SUFFIXES)
    folder.ensure()
    (tmp_path / "outside.npz").write_bytes(b"secret")
    os.symlink(tmp_path / "outside.npz", folder.root / "link.npz")
    with pytest.raises(FileRefused, match="link out of the folder"):
        folder.path_for("link.npz", suffixes=MODEL_SUFFIXES)
    (folder.root / "inside.npz").write_bytes(b"x")
    os.symlink(folder.root / "inside.npz", folder.root / "alias.npz")
    assert folder.path_for("alias.npz", suffixes=MODEL_SUFFIXES, must_exist=True)


def test_save_model_outside_the_folder_writes_nothing(app: Any, tmp_path: Path) -> None:
    collect_and_train(app)
    root = app.files.root
    root.mkdir(parents=True, exist_ok=True)
    target = tmp_path / "outside.npz"
    target.write_bytes(b"keep me")
    os.symlink(target, root / "link.npz")
    before = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()}
    escape = tmp_path / "escape.npz"
    for name in ("../x.npz", str(escape), "/tmp/x.npz", "link.npz"):
        app.controls.model_path_text.value = name
        assert not app.on_save(), name
        assert app.wait_idle(30)
        assert "Save model** refused" in app.controls.status_md.content, (
            name,
            app.controls.status_md.content,
        )
    after = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()}
    assert after == before, "a refused save wrote a file"
    assert not (tmp_path / "x.npz").exists() and not escape.exists()
    assert target.read_bytes() == b"keep me"
    # A plain name is written inside the folder.
    app.controls.model_path_text.value = "ok.npz"
    assert app.on_save() and app.wait_idle(30)
    assert (root / "ok.npz").is_file() and not app.state.errors, app.state.errors
