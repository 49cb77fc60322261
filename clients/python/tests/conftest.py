"""A real ``bopah serve`` process on a free port with a temporary data directory, for the whole
test session. The binary is ``$BOPAH_BIN``, else the repository's ``target/release/bopah``."""

from __future__ import annotations

import os
import socket
import subprocess
import time
from pathlib import Path

import httpx
import pytest

from bopah_client import Client

REPO = Path(__file__).resolve().parents[3]


def _binary() -> Path:
    path = Path(os.environ.get("BOPAH_BIN", REPO / "target" / "release" / "bopah"))
    if not path.exists():
        pytest.exit(f"no bopah binary at {path}: run `cargo build --release` or set BOPAH_BIN", returncode=2)
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(data_dir: Path, *extra: str):
    """Start ``bopah serve`` on a free port; yield its URL; stop it."""
    port = _free_port()
    log = open(data_dir / "server.log", "wb")
    proc = subprocess.Popen(
        [str(_binary()), "serve", "--listen", f"127.0.0.1:{port}", "--data-dir", str(data_dir), "--workers", "2", *extra],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    while True:
        try:
            if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                break
        except httpx.TransportError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError(f"bopah serve did not start: {(data_dir / 'server.log').read_text()}")
        time.sleep(0.1)
    yield url
    proc.terminate()
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
    log.close()


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    yield from _serve(tmp_path_factory.mktemp("bopah-data"))


def make_key(data_dir: Path, tenant: str, role: str) -> str:
    """A new API key, as an operator makes one (``bopah keys create``)."""
    out = subprocess.run(
        [str(_binary()), "keys", "create", "--tenant", tenant, "--role", role, "--data-dir", str(data_dir)],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    import json

    return json.loads(out)["key"]


@pytest.fixture(scope="session")
def keyed_server(tmp_path_factory):
    """A server with ``--auth keys``, and a function that makes keys for it (its
    ``data_dir``: the server's data directory, for the other operator commands)."""
    data_dir = tmp_path_factory.mktemp("bopah-keyed")

    def make(tenant: str, role: str = "member") -> str:
        return make_key(data_dir, tenant, role)

    make.data_dir = data_dir  # type: ignore[attr-defined]
    for url in _serve(data_dir, "--auth", "keys"):
        yield url, make


@pytest.fixture()
def client(server):
    with Client(server) as c:
        yield c
