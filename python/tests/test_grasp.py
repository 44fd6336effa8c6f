"""The microgripper through the Python client: two fingers of a real selfsensed on the
simulated backend with an object between them (``[backend.sim.object]``)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

import selfsense
from selfsense import GraspError, SimDaemon

from .conftest import MODEL, _binary

OBJECT = """[backend.sim.object]
fingers = [0, 1]
gap_m = 30e-6
width_m = 20e-6
stiffness_n_per_m = 1000.0
substrate_friction_n = 1e-4
"""


@pytest.fixture(scope="module")
def gripper(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SimDaemon]:
    d = SimDaemon(
        MODEL, binary=_binary(), channels=2, sim=OBJECT, directory=tmp_path_factory.mktemp("g")
    )
    yield d
    assert d.stop() == 0, d.log()


def test_grasp_holds_the_force_and_release_opens(gripper: SimDaemon) -> None:
    with gripper.client() as c:
        st = c.grasp("2mN", speed="20um/s", fingers=[0, 1])
        assert [ch.grasp for ch in st.channels] == ["held", "held"]
        assert all(ch.mode == "force" for ch in st.channels)
        assert all(abs(ch.f_hat_n - 2e-3) < 0.2e-3 for ch in st.channels)
        st = c.release()
        assert all(ch.grasp is None and ch.mode == "observe" for ch in st.channels)
        assert all(abs(ch.u_v) < 1e-9 for ch in st.channels)  # back at 0 V


def test_a_grasp_that_finds_nothing_raises(gripper: SimDaemon) -> None:
    with gripper.client() as c:
        with pytest.raises(GraspError) as e:
            c.grasp("2mN", max_travel="2um")
        assert e.value.outcome == "no-object"
        c.release()
        with pytest.raises(selfsense.DaemonError) as d:
            c.grasp("9mN")  # beyond the model's force range
        assert d.value.code == "not-permitted" and "force range" in d.value.message
