"""Fixtures of the deploy tests: test certificates (openssl) and a `vtt router` subprocess."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
ROLES = ("router", "actor", "replay", "learner", "stranger")  # stranger: a CN no ACL subject has


def _openssl(*args: str) -> None:
    subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)


def _ca(out: Path, name: str) -> tuple[Path, Path]:
    key, pem = out / f"{name}.key", out / f"{name}.pem"
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
             "-nodes", "-keyout", str(key), "-out", str(pem), "-days", "2", "-subj", f"/CN={name}",
             "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign")
    return pem, key


def _leaf(out: Path, cn: str, ca: tuple[Path, Path], san: str) -> None:
    d = out / cn
    d.mkdir(parents=True, exist_ok=True)
    ext = d / "ext.cnf"
    ext.write_text(f"subjectAltName={san}\nbasicConstraints=CA:FALSE\n"
                   "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n")
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", str(d / "key.pem"), "-out", str(d / "csr.pem"), "-subj", f"/CN={cn}")
    _openssl("x509", "-req", "-in", str(d / "csr.pem"), "-CA", str(ca[0]), "-CAkey", str(ca[1]),
             "-CAcreateserial", "-out", str(d / "cert.pem"), "-days", "2", "-extfile", str(ext))


def make_certs(out: Path, san: str = "DNS:localhost,IP:127.0.0.1") -> Path:
    """A CA (out/ca.pem), one certificate per ROLES (out/<cn>/cert.pem, key.pem, CN=<cn>) and
    out/impostor/: CN=actor, but signed by another CA."""
    out.mkdir(parents=True, exist_ok=True)
    ca = _ca(out, "ca")
    for cn in ROLES:
        _leaf(out, cn, ca, san)
    other = _ca(out, "other-ca")
    _leaf(out / "other", "actor", other, san)
    shutil.move(str(out / "other" / "actor"), str(out / "impostor"))
    return out


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not on PATH (needed to make test certificates)")
    return make_certs(tmp_path_factory.mktemp("tls"))


def tls_router_settings(certs: Path) -> list[str]:
    """`vtt router --set` arguments that point router-tls.json5 at the test certificates."""
    tls = "transport/link/tls"
    return ["--set", f'{tls}/root_ca_certificate="{certs / "ca.pem"}"',
            "--set", f'{tls}/listen_certificate="{certs / "router" / "cert.pem"}"',
            "--set", f'{tls}/listen_private_key="{certs / "router" / "key.pem"}"']


class RouterProcess:
    """`python -m services.cli router ...` as a subprocess; waits for its startup line."""

    def __init__(self, args: list[str], log: Path, netns: str | None = None):
        self.log_path = log
        self._log = open(log, "wb")  # noqa: SIM115 - closed in stop()
        argv = [sys.executable, "-m", "services.cli", "router", *args]
        if netns:
            argv = ["ip", "netns", "exec", netns, *argv]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(argv, cwd=REPO, stdout=self._log, stderr=subprocess.STDOUT,
                                     env=env)

    def text(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait_up(self, timeout: float = 30.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in self.text().splitlines():
                if line.startswith("vtt router: up"):
                    return line
            if self.proc.poll() is not None:
                raise RuntimeError(f"vtt router exited {self.proc.returncode}:\n{self.text()}")
            time.sleep(0.1)
        raise TimeoutError(f"vtt router not up after {timeout}s:\n{self.text()}")

    def stop(self, timeout: float = 20.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._log.close()
        return self.proc.returncode


@pytest.fixture
def start_router(tmp_path):
    """start_router(args, netns=None) -> a RouterProcess that is up; all stopped at the end."""
    started: list[RouterProcess] = []

    def start(args: list[str], netns: str | None = None, timeout: float = 30.0):
        router = RouterProcess(args, tmp_path / f"router-{len(started)}.log", netns=netns)
        started.append(router)
        router.wait_up(timeout)
        return router

    yield start
    for router in started:
        router.stop()


@pytest.fixture
def tls_settings(certs) -> list[str]:
    return tls_router_settings(certs)


@pytest.fixture
def cert_factory():
    """make_certs(out, san): certificates for other names (e.g. a router's IP address)."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not on PATH (needed to make test certificates)")
    return make_certs
