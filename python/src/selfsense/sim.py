"""A throw-away ``selfsensed`` on the simulated plant, for tests, notebooks and examples.

:class:`SimDaemon` writes a daemon config into a temporary directory (the socket and the
recordings there too), starts ``selfsensed`` on it and waits until it answers; it needs no
root and no real time (``lock_memory = false``; ``overrun_limit = 0`` so that a loaded
machine never faults the loop). Leaving the ``with`` block shuts it down.

>>> with SimDaemon(model="config/paper-actuator.toml") as d:    # doctest: +SKIP
...     with d.client() as c:
...         print(c.status().loop_state)
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from .client import Client, Closing

__all__ = ["SimDaemon", "find_selfsensed"]


def find_selfsensed(binary: str | os.PathLike[str] | None = None) -> Path:
    """The daemon binary: ``binary``, else ``$SELFSENSED``, else ``selfsensed`` on the PATH;
    :class:`FileNotFoundError` naming them when none exists."""
    candidate = binary or os.environ.get("SELFSENSED") or shutil.which("selfsensed")
    if candidate is None or not Path(candidate).is_file():
        raise FileNotFoundError(
            f"selfsensed not found ({candidate or 'not on the PATH'}): build it (cargo build "
            "-p selfsense-daemon) and point $SELFSENSED at target/debug/selfsensed"
        )
    return Path(candidate)


class SimDaemon(Closing):
    """``selfsensed`` on the simulated plant in a temporary directory; a context manager.

    ``model``: the actuator model file (``config/paper-actuator.toml``), one channel per
    entry of ``channels`` copies; ``binary``: see :func:`find_selfsensed`; ``daemon``:
    extra lines of the ``[daemon]`` table (``"client_idle_timeout_s = 2.0"``); ``seed``:
    the simulated plant's noise seed; ``directory``: where to put everything (a new
    temporary directory, removed at the end, when ``None``); ``sim``: extra tables after
    ``[backend.sim]`` (the gripper's object: ``"[backend.sim.object]\\ngap_m = 30e-6 ..."``).
    """

    def __init__(
        self,
        model: str | os.PathLike[str],
        binary: str | os.PathLike[str] | None = None,
        channels: int = 1,
        daemon: str = "",
        seed: int = 3,
        directory: str | os.PathLike[str] | None = None,
        start_timeout: float = 60.0,
        sim: str = "",
    ) -> None:
        self.binary = find_selfsensed(binary)
        """The daemon binary."""
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        if directory is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="selfsensed-")
            directory = self._tmp.name
        self.dir = Path(directory)
        """The directory of the config, socket, log and recordings."""
        self.socket = self.dir / "selfsensed.sock"
        """The daemon's socket."""
        self.config = self.dir / "selfsensed.toml"
        """The daemon's config file."""
        self.log_path = self.dir / "selfsensed.log"
        """The daemon's stderr."""
        model_path = Path(model).resolve()
        text = (
            f"[daemon]\nsocket = {_toml(self.socket)}\nrecording_dir = {_toml(self.dir)}\n"
            "lock_memory = false\noverrun_limit = 0\nring_frames = 262144\n"
            f'{daemon}\n[backend]\nkind = "sim"\n[backend.sim]\nseed = {seed}\n{sim}\n'
        )
        text += f"[[channel]]\nmodel = {_toml(model_path)}\n" * channels
        self.config.write_text(text)
        with open(self.log_path, "wb") as log:
            self.process = subprocess.Popen(
                [str(self.binary), "--config", str(self.config)],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=log,
            )
        try:
            self._wait_ready(start_timeout)
        except BaseException:
            self.kill()
            raise

    def _wait_ready(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while True:
            if self.process.poll() is not None:
                raise RuntimeError(
                    f"selfsensed exited at start ({self.process.returncode}):\n{self.log()}"
                )
            if self.socket.exists():
                try:
                    with self.client() as c:
                        c.status()
                    return
                except ConnectionError:
                    pass
            if time.monotonic() > deadline:
                raise TimeoutError(f"selfsensed did not answer within {timeout} s:\n{self.log()}")
            time.sleep(0.05)

    def client(self, timeout: float = 30.0) -> Client:
        """A :class:`~selfsense.Client` of this daemon."""
        return Client(self.socket, timeout=timeout)

    def log(self) -> str:
        """The daemon's stderr so far."""
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout: float = 60.0) -> int:
        """Shut the daemon down through the socket and wait for it; its exit code. Killed if
        it does not answer or exit within ``timeout`` s."""
        if self.process.poll() is None:
            try:
                with self.client(timeout=timeout) as c:
                    c.shutdown()
                self.process.wait(timeout)
            except (OSError, subprocess.TimeoutExpired):
                self.kill()
        self._cleanup()
        return self.process.returncode

    def kill(self) -> None:
        """Kill the daemon (SIGKILL) and wait for it."""
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        self._cleanup()

    def _cleanup(self) -> None:
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def close(self) -> None:
        """Stop the daemon (the context manager's exit)."""
        self.stop()


def _toml(p: Path) -> str:
    """A path as a TOML basic string (JSON's escapes are TOML's)."""
    return json.dumps(str(p))
