"""The simulated radio world in a process of its own: a step computed while the mission's process flies the vehicle.

A tick of the simulated mission is radio world, frames, estimation, decisions, vehicle, in that order, and each
needs the one before. Except on a tick without a decision (four ticks in five): the vehicle's tick then needs
nothing of this tick's frames, so :func:`wi2sar.mission.loop.run_mission` flies the vehicle ahead through those
ticks up to the next that decides, asking for each one's step as the vehicle gets there, and this process computes
the steps back to back while the mission's turns their frames into snapshots (both are pure Python, so a thread
would wait for the GIL; a process runs on the second CPU). The world is the same
:class:`wi2sar.sim.world.RadioWorld`, stepped with the same poses in the same order: the captures are the same
bytes, and so is everything decided from them (tests/test_mission_parts.py). The child also writes the per-NIC
capture files (``OUT/nic``), off the mission's loop: each step's captures once it is answered and no step waits
(while the mission decides), when it also makes the next steps' beacons. It does not import JAX (about 0.5 s of
each mission's startup) unless it tabulates a beam that is not in the user cache yet.

The child is ``python -m wi2sar.sim.world_process R W`` with two pipe descriptors (not ``multiprocessing``, whose
spawn re-imports the caller's main script); requests are pickles each led by its length (:class:`_Requests`),
answers are pickles. A mission's child is kept idle for the process's next mission (a study or a test suite flies
many: the child's start, ~1 s, is paid once), which builds its own world in it with the caller's ``WI2SAR_*``
settings of that moment. A world error in the child is raised in the mission's process with the child's traceback; a
child that dies is an error there too.
"""

from __future__ import annotations

import atexit
import os
import pickle
import select
import subprocess
import sys
from pathlib import Path

import numpy as np


class WorldProcess:
    """A :class:`wi2sar.sim.world.RadioWorld` (built from the same arguments) in a child process, with its
    interface: ``nic_ids``, ``bssids``, ``stations``, ``counters``, ``step``; and ``step_begin`` / ``step_end``,
    the step split so the caller works while the child computes (several steps may be begun: their captures come
    back in order). The child builds the world while the caller goes on (``nic_ids`` and ``bssids`` are the
    layout's, known at once). :meth:`nic_recorder`: the per-NIC capture files written by the child, each step's
    captures as it computes them (the mission's recorder, :class:`wi2sar.mission.recorder.Recorder`, asks)."""

    def __init__(self, scenario, layout, seed: int = 0, template=None, offsets_db=None, away_from=None):
        from wi2sar.sim.world import nic_groups, nic_mac

        self.nic_ids = list(nic_groups(layout))
        self.bssids = {nic: nic_mac(k) for k, nic in enumerate(self.nic_ids)}
        # the world's stations are the scenario's victims and bystanders (RadioWorld), so their number is known now
        self.n_stations = len(scenario.victims) + sum(b.count for b in scenario.bystanders)
        # a child the last mission of this process left idle (its imports done), else a new one
        while _IDLE and (_IDLE[-1][3] != os.getpid() or _IDLE[-1][0].poll() is not None):
            _IDLE.pop()  # ended, or this process's parent's (a fork): not ours to talk to
        self._proc, self._req, self._ans = _IDLE.pop()[:3] if _IDLE else _spawn()
        self._pending = 0  # steps begun whose captures are not read yet
        self._broken: RuntimeError | None = None
        self._state = None  # (stations, counters) as of the last step, fetched when read
        if away_from is not None:  # (cpu, the CPUs allowed): built and stepped on another CPU than the mission's
            self._send(("pin", int(away_from[0]), sorted(away_from[1])))
        self._send(("build", scenario, layout, int(seed), template,
                    None if offsets_db is None else np.asarray(offsets_db, float),
                    {k: v for k, v in os.environ.items() if k.startswith("WI2SAR_")}))
        self._ready = False

    # -- the pipe
    def _send(self, msg) -> None:
        if self._broken is not None:
            raise self._broken
        try:
            _write_request(self._req, msg)
        except (BrokenPipeError, OSError) as exc:
            raise RuntimeError(f"radio world process: gone ({self._why()})") from exc

    def _recv(self):
        if self._broken is not None:  # one failure, raised again: the child's answers are out of step after it
            raise self._broken
        try:
            kind, value = pickle.load(self._ans)
        except (EOFError, OSError, pickle.UnpicklingError) as exc:
            self._broken = RuntimeError(f"radio world process: gone ({self._why()})")
            raise self._broken from exc
        if kind == "error":  # the child's traceback: its last line first
            self._broken = RuntimeError(f"radio world process: {value.splitlines()[-1]}\n{value}")
            raise self._broken
        return value

    def _why(self) -> str:
        code = self._proc.poll()
        return f"exit {code}" if code is not None else "no answer"

    def _wait_ready(self) -> None:
        if not self._ready:
            self._recv()
            self._ready = True

    # -- the world's interface
    def step_begin(self, t0_s: float, t1_s: float, pose) -> None:
        """Start :meth:`wi2sar.sim.world.RadioWorld.step` over [t0, t1) with the drone at ``pose`` (after the steps
        begun before it)."""
        self._wait_ready()
        self._send(("step", float(t0_s), float(t1_s), np.asarray(pose.pos_ned, float).tolist(),
                    np.asarray(pose.rotation, float).tolist()))  # floats: a list pickles faster than an array
        self._pending += 1
        self._state = None

    def step_end(self) -> list:
        """The captures of the earliest step begun and not read yet, as (nic, t_s, frame bytes) tuples (waits for
        them)."""
        if not self._pending:
            raise RuntimeError("radio world process: no step begun")
        self._pending -= 1
        return self._recv()

    def step(self, t0_s: float, t1_s: float, pose) -> list:
        self.step_begin(t0_s, t1_s, pose)
        return self.step_end()

    def _drain(self) -> None:
        """Read (and drop) the captures of every step begun: what follows is the world after them."""
        while self._pending:
            self.step_end()

    def _fetch(self):
        if self._state is None:
            self._wait_ready()
            self._drain()
            self._send(("state",))
            self._state = self._recv()
        return self._state

    @property
    def stations(self) -> list:
        """The world's stations (the simulation's truth), as of the last step."""
        return self._fetch()[0]

    @property
    def counters(self) -> dict:
        return self._fetch()[1]

    def nic_recorder(self, directory) -> _NicFiles:
        """The per-NIC capture files (:class:`wi2sar.runtime.records.NicRecorder` of this world, in
        ``directory``) kept by the child: it records each step's captures, with the step's start, once it has
        answered it and no step waits (the same files as a recorder in this process writes, off this process's
        loop). Not waited for: the child answers only an error (raised at the next answer read)."""
        self._send(("nic", str(directory)))
        return _NicFiles(self)

    def close(self) -> None:
        """Done with the world: its child is kept idle for this process's next mission (one at most), else ended
        (a close request, then a bounded wait, then kill)."""
        if (self._broken is None and not self._pending and self._ready and not _IDLE
                and self._proc.poll() is None):
            _IDLE.append((self._proc, self._req, self._ans, os.getpid()))
            self._broken = RuntimeError("radio world process: closed")
            return
        self._broken = self._broken or RuntimeError("radio world process: closed")
        _end(self._proc, self._req, self._ans)


class _NicFiles:
    """:meth:`WorldProcess.nic_recorder`: the recorder's per-NIC files, written in the world's process."""

    def __init__(self, world: WorldProcess):
        self._world = world

    def write(self, captures, t0_s: float | None = None) -> None:
        """Nothing to do here: the child records each step's captures itself (:meth:`WorldProcess.nic_recorder`)."""

    def close(self, stations=()) -> None:
        """Write what is buffered and close the files (with the world's truth, ``truth.jsonl``, when ``stations``
        are given: the child's own, which they are)."""
        w = self._world
        w._drain()  # every begun step is recorded first
        w._send(("nic-close", len(stations) > 0))
        w._recv()


_IDLE: list = []  # (process, request pipe, answer pipe, owner pid) of a child no mission uses


def _spawn():
    """A new child (``python -m wi2sar.sim.world_process R W``) importing the same ``wi2sar`` as this process."""
    r_req, w_req = os.pipe()
    r_ans, w_ans = os.pipe()
    pkg_root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([pkg_root, os.environ.get("PYTHONPATH", "")]).rstrip(
        os.pathsep))
    # the child computes on one CPU (pinned by the mission): NumPy's and SciPy's OpenBLAS start one thread, not one per
    # CPU. A second thread pinned beside the first spins while it waits: with SciPy imported before the pin
    # (_preload), the world's build took 0.83-0.95 s wall and 1.1-1.3 s of CPU, and the mission's startup 1.24-1.54 s
    # against 0.79-0.99 s with one thread (3 alternating runs each; the same frames)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    try:
        proc = subprocess.Popen([sys.executable, "-m", "wi2sar.sim.world_process", str(r_req), str(w_ans)],
                                pass_fds=(r_req, w_ans), env=env, stdin=subprocess.DEVNULL)
    finally:
        os.close(r_req)
        os.close(w_ans)
    return proc, os.fdopen(w_req, "wb"), os.fdopen(r_ans, "rb")


def _end(proc, req, ans) -> None:
    """End a child: a close request, then a bounded wait, then kill."""
    try:
        _write_request(req, ("close",))
    except (OSError, ValueError):
        pass
    for f in (req, ans):
        try:
            f.close()
        except OSError:
            pass
    try:
        proc.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _write_request(req, msg) -> None:
    """One request: its pickle's length (4 bytes, little-endian), then the pickle (the child can tell a waiting
    request from none without blocking: :class:`_Requests`)."""
    data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
    req.write(len(data).to_bytes(4, "little") + data)
    req.flush()


class _Requests:
    """The child's end of the request pipe: whole requests read off the descriptor into its own buffer."""

    def __init__(self, fd: int):
        self.fd, self.buf = fd, bytearray()

    def _read(self) -> bool:
        data = os.read(self.fd, 1 << 16)
        self.buf += data
        return bool(data)

    def waiting(self) -> bool:
        """Is a request here or on its way (bytes of one in the pipe)? Never blocks."""
        if self.buf:
            return True
        readable, _, _ = select.select([self.fd], [], [], 0.0)
        return bool(readable)

    def next(self):
        """The next request (waits for it); EOFError when the pipe is closed."""
        buf = self.buf
        while len(buf) < 4 or len(buf) < 4 + int.from_bytes(buf[:4], "little"):
            if not self._read():
                raise EOFError
        n = 4 + int.from_bytes(buf[:4], "little")
        msg = pickle.loads(buf[4:n])
        del buf[:n]
        return msg


@atexit.register
def _end_idle() -> None:
    while _IDLE:
        proc, req, ans, owner = _IDLE.pop()
        if owner == os.getpid():  # a forked copy of this process leaves its parent's child alone
            _end(proc, req, ans)


def _serve(r_fd: int, w_fd: int) -> None:
    """The child: build the world, then answer steps until asked to close (or the pipe closes)."""
    import gc
    import traceback
    from collections import deque

    req, ans = _Requests(r_fd), os.fdopen(w_fd, "wb")

    def answer(kind: str, value) -> None:
        pickle.dump((kind, value), ans, protocol=pickle.HIGHEST_PROTOCOL)
        ans.flush()

    _preload()
    world = nic = None
    unwritten: deque = deque()  # (captures, step start) answered and not yet recorded, in order

    def record_all() -> None:
        """Every answered step's captures into the NIC files, in order (before anything else reads them)."""
        while unwritten:
            nic.write(*unwritten.popleft())

    def while_idle() -> None:
        """While no request waits (the mission's process is deciding, and the next step needs its decision): the
        answered steps' captures into the NIC files, in order, then the next steps' beacons
        (:meth:`wi2sar.sim.world.RadioWorld.prepare`)."""
        while unwritten and not req.waiting():
            nic.write(*unwritten.popleft())
        if world is not None and not unwritten and not req.waiting():
            world.prepare()

    while True:
        try:
            while_idle()
        except Exception:  # noqa: BLE001 -- raised in the mission's process at its next answer read
            answer("error", traceback.format_exc().strip())
        try:
            msg = req.next()
        except EOFError:
            record_all()
            return
        try:
            if msg[0] == "step":
                from wi2sar.sim.world import Pose

                # plain tuples: a NamedTuple pickles 8x slower (what the mission reads is the fields, in order)
                caps = list(map(tuple, world.step(msg[1], msg[2], Pose(np.array(msg[3]), np.array(msg[4])))))
                answer("ok", caps)
                if nic is not None:  # recorded after the answer, when no step waits: the mission goes on meanwhile
                    unwritten.append((caps, msg[1]))
                continue
            record_all()
            if msg[0] == "build":
                from wi2sar.sim.world import RadioWorld

                _, sc, layout, seed, template, offsets, env = msg
                if nic is not None:  # the last mission's files, left open by a mission that failed
                    nic.close()
                    nic = None
                for k in [k for k in os.environ if k.startswith("WI2SAR_") and k not in env]:
                    del os.environ[k]  # the caller's settings as of this mission (the cache folder, ...)
                os.environ.update(env)
                gc.unfreeze()  # the last mission's world is garbage now
                world = RadioWorld(sc, layout, seed, template=template, offsets_db=offsets)
                # the collector as the mission's loop has it (wi2sar.doa.finder.flight_gc, not imported here: it
                # imports JAX): the world's tables frozen, generation 0 every 20,000 allocations (frames live briefly)
                gc.freeze()
                gc.set_threshold(max(gc.get_threshold()[0], 20_000), *gc.get_threshold()[1:])
                answer("ok", None)
            elif msg[0] == "nic":
                from wi2sar.runtime.records import NicRecorder

                nic = NicRecorder.for_source(msg[1], world)  # no answer (the caller does not wait for it)
            elif msg[0] == "nic-close":
                nic, done = None, nic
                if done is not None:
                    done.close(world.stations if msg[1] else ())
                answer("ok", None)
            elif msg[0] == "state":
                answer("ok", (world.stations, dict(world.counters)))
            elif msg[0] == "pin":  # no answer (the caller does not wait for it)
                if hasattr(os, "sched_getaffinity"):
                    pool = set(msg[2]) if msg[2] else os.sched_getaffinity(0)  # a child started pinned: the caller's
                    others = sorted(pool - {msg[1]})
                    if others:
                        os.sched_setaffinity(0, {others[0]})
            elif msg[0] == "close":
                return
        except Exception:  # noqa: BLE001 -- handed to the mission's process, which raises it
            answer("error", traceback.format_exc().strip())


def _preload() -> None:
    """The child's imports for a build (the world, its channel's SciPy filter, the scenario and layout its request
    unpickles into, the NIC files): a prestarted child (:func:`prestart`) makes them while the mission's process
    imports JAX, so the build itself is only the world's arrays (alone: 0.5-0.65 s with them, ~0.3 s without)."""
    import scipy.ndimage  # noqa: F401 -- wi2sar.sim.channel.ShadowField's gaussian_filter (~0.3 s)

    import wi2sar.array.layout  # noqa: F401
    import wi2sar.runtime.records  # noqa: F401
    import wi2sar.sim.world  # noqa: F401


def prestart() -> None:
    """Start this process's world child now, idle (Python's start and the imports a build needs, :func:`_preload`,
    then run while this process imports JAX); the next :class:`WorldProcess` builds its world in it. For ``wi2sar
    mission`` and its benchmark, before their imports."""
    if available() and not any(e[3] == os.getpid() and e[0].poll() is None for e in _IDLE):
        _IDLE.append((*_spawn(), os.getpid()))


def available() -> bool:
    """Whether a world process can run beside the mission: a second CPU for it, and not turned off
    (``WI2SAR_WORLD_PROCESS=0``)."""
    if os.environ.get("WI2SAR_WORLD_PROCESS", "1") == "0":
        return False
    try:
        return len(os.sched_getaffinity(0)) >= 2
    except AttributeError:
        return (os.cpu_count() or 1) >= 2


if __name__ == "__main__":
    _serve(int(sys.argv[1]), int(sys.argv[2]))


__all__ = ["WorldProcess", "available", "prestart"]
