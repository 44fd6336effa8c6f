"""The real daemon for the tests: ``selfsensed`` on the simulated plant in a temporary
directory, one for the whole session (``$SELFSENSED``, else the workspace's
``${CARGO_TARGET_DIR:-target}/debug/selfsensed``)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

import selfsense
from selfsense.sim import SimDaemon, find_selfsensed

REPO = Path(__file__).resolve().parents[2]
MODEL = REPO / "config" / "paper-actuator.toml"
IDLE_TIMEOUT_S = 2.0


def _binary() -> Path:
    try:
        return find_selfsensed()
    except FileNotFoundError:
        target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
        return find_selfsensed(target / "debug" / "selfsensed")


@pytest.fixture(scope="session")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SimDaemon]:
    """The session's daemon (a short idle timeout, to exercise the client's reconnect)."""
    d = SimDaemon(
        MODEL,
        binary=_binary(),
        directory=tmp_path_factory.mktemp("daemon"),
        daemon=f"client_idle_timeout_s = {IDLE_TIMEOUT_S}",
    )
    yield d
    code = d.stop()
    assert code == 0, f"selfsensed exited {code}:\n{d.log()}"


@pytest.fixture
def client(daemon: SimDaemon) -> Iterator[selfsense.Client]:
    """A client of the session's daemon, which it first puts back to rest: no fault, no
    recording, no object, automatic contact detection, observe at 0 V, the self-calibration
    back at the model file's values (what a test's few seconds of declared free motion
    taught it is not the next test's business: docs/self-calibration.md measures how a
    short free phase can leave F_hat 0.1 mN off)."""
    with daemon.client() as c:
        c.clear_fault()
        if c.status().recording is not None:
            c.record_stop()
        c.sim_contact(None)
        c.sim_fault(None)
        c.contact_mode("auto")
        c.mode("observe")
        c.ref("0V")
        c.calibration("reset")
        yield c
