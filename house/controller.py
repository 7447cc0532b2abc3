"""The unmodified `ai2thor.controller.Controller` with a watchdog on its simulator child.

Why: ai2thor 5.0 opens its two FIFOs with a blocking open(), so a child that dies before opening its end
(an import error, an early kill) leaves the Controller waiting forever; a child that dies later makes its
reader see end-of-file and spin a core until its 100 s timeout, which then names neither the exit nor the
cause (that sits in `~/.ai2thor/log/unity.log`); a stopped child stalls every step for those 100 s; and a
failed constructor (`scene="FloorPlan9999"`) leaves the child running until the parent exits.
`WatchedController` is the same Controller (a subclass; ai2thor's code is not touched) that reports a
dead, hung or stopped child within seconds (SimExited: its exit status and the last lines of its log),
gives every answer a deadline, and kills its child when its own constructor fails. It drives the
built-in house or Unity AI2-THOR alike.

    from house.controller import house_controller
    c = house_controller(scene="FloorPlan1", width=300, height=300)   # the built-in house over FIFO
"""
import os
import select
import signal
import subprocess
import threading
import time
from pathlib import Path

from ai2thor.build import ExternalBuild
from ai2thor.controller import Controller
from ai2thor.fifo_server import FifoServer

from house import fifo
from house.materials import DEFAULT_LOOK
from house.config import ALFRED_CAMERA

ACTION_SECONDS = 30.0  # default deadline for one answer (the house answers in well under a second)
START_SECONDS = 60.0   # the house's deadline to open its pipes and say hello (it needs about a second)
EXIT_WAIT = 2.0        # seconds a child that closed its answer pipe gets to exit before it is killed
POLL_SECONDS = 0.1     # how often the watchdog looks at the child
RELEASE_SECONDS = 10.0 # how long after the child's death the watchdog keeps releasing blocked opens
LOG_LINES = 4          # how many of the child's last log lines a report quotes


class SimExited(RuntimeError):
    """The simulator child exited, closed its answer pipe or stopped answering while the Controller
    needed it. `cause`: the same without the pid and the log, for counting failures."""

    def __init__(self, message, cause=None, doing=""):
        super().__init__(message)
        self.cause, self.doing = cause or message, doing


class SimTimeout(SimExited):
    """The simulator child did not answer within its deadline (it was killed)."""


def process_state(pid):
    """'stopped' (by SIGSTOP or Ctrl-Z), 'running', or '' when Linux's /proc cannot tell."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return ""
    return {"T": "stopped", "t": "stopped", "Z": ""}.get(state, "running")


def exit_status(proc, note=""):
    """How a child ended, in words (`note`: what the watchdog did to it first, if anything); a child that
    is still running is killed first (it closed its pipe)."""
    if proc is None:
        return "had no process"
    try:
        code = proc.wait(timeout=EXIT_WAIT)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return "closed its answer pipe but kept running: killed"
    how = f"was killed by {signal.Signals(-code).name}" if code < 0 else f"exited with code {code}"
    return f"{note} and {how}" if note else how


def sim_exited(proc, note=""):
    """SimExited saying how the child `proc` ended (waiting up to EXIT_WAIT for it)."""
    status = exit_status(proc, note)
    pid = f" (pid {proc.pid})" if proc is not None else ""
    return SimExited(f"the simulator{pid} {status}", f"the simulator {status}")


def log_tail(path, start=0, lines=LOG_LINES):
    """The last `lines` non-empty lines written to a log file after byte `start`, joined by ' | ' ('' when
    it cannot be read). The log is shared by every child, so only what follows this child's launch counts."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(start, f.tell() - 16384))
            text = f.read().decode("utf-8", "replace")
    except OSError:
        return ""
    return " | ".join([line.strip() for line in text.splitlines() if line.strip()][-lines:])


def release_blocked_open(server):
    """Unblock a Controller stuck in open() on a pipe whose other end the dead child never opened: open
    that other end ourselves, without blocking, and close it at once. The Controller's open() then
    returns, its read sees end-of-file (SimExited) or its write a broken pipe. A pipe nobody waits on
    refuses a writer (ENXIO) or is a harmless reader: either way nothing changes."""
    for path, flags, opened in ((server.server_pipe_path, os.O_WRONLY, server.server_pipe),
                                (server.client_pipe_path, os.O_RDONLY, server.client_pipe)):
        if opened is None:
            try:
                os.close(os.open(path, flags | os.O_NONBLOCK))
            except OSError:
                pass


def watch_child(server, proc, start_seconds):
    """The watchdog thread of one child: kills it when it has not opened both pipes within
    `start_seconds` (hung or stopped while starting), and once it is dead releases the Controller from
    any blocking open(). It ends when both pipes are open (then end-of-file and the read deadline take
    over), when the server stops, or a while after the child's death."""
    deadline = time.monotonic() + start_seconds
    gone = None   # when the child was first seen dead
    while not server.stopped and (server.server_pipe is None or server.client_pipe is None):
        if proc.poll() is None and time.monotonic() > deadline:
            state = process_state(proc.pid)
            server.note = f"did not open its pipes within {start_seconds:g} s" + (f" (it was {state})" if state else "")
            proc.kill()
        if proc.poll() is not None:
            gone = gone or time.monotonic()
            if time.monotonic() - gone > RELEASE_SECONDS:
                return
            release_blocked_open(server)
        time.sleep(POLL_SECONDS)


class WatchedFifoServer(FifoServer):
    """ai2thor's FIFO server, except that end-of-file on the answer pipe (the child is gone) raises
    SimExited at once instead of spinning on it until the timeout, and a read past its deadline raises
    SimTimeout naming the child's state."""

    stopped = False
    note = ""   # what the watchdog did to the child

    def _read_with_timeout(self, server_pipe, message_size, timeout):
        deadline = None if timeout is None else time.monotonic() + timeout
        message = b""
        while len(message) < message_size:
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not select.select([server_pipe], [], [], wait)[0]:
                raise self._timed_out(timeout)
            part = os.read(server_pipe.fileno(), message_size - len(message))
            if not part:
                raise sim_exited(self.unity_proc, self.note)
            message += part
        return message

    def _timed_out(self, timeout):
        """SimTimeout for an answer later than `timeout` seconds; the child is killed (the Controller
        cannot talk to it any more)."""
        proc = self.unity_proc
        state = process_state(proc.pid) if proc is not None else ""
        self.note = f"did not answer within {timeout:g} s" + (f" (it was {state})" if state else "")
        if proc is not None:
            proc.kill()
            proc.wait()
        err = sim_exited(proc, self.note)
        return SimTimeout(str(err), err.cause)

    def stop(self):
        """ai2thor's stop, except that a pipe the dead child left full or broken still closes quietly."""
        self.stopped = True
        for pipe in (self.client_pipe, self.server_pipe):
            if pipe is not None:
                try:
                    pipe.close()
                except OSError:   # unsent bytes to a child that is gone: nothing to lose
                    pass
        if self.unity_proc is not None and self.unity_proc.poll() is None:
            self.unity_proc.kill()


class WatchedController(Controller):
    """`ai2thor.controller.Controller` whose dead, hung or stopped child is reported within seconds
    (SimExited: its exit status and the last lines of its log) and whose failed constructor leaves no
    child behind. `server_timeout` is the deadline of each answer (default ACTION_SECONDS) and
    `server_start_timeout` the child's deadline to open its pipes and say hello (ai2thor's 300 s by
    default, which a first Unity launch may need; the house's is START_SECONDS)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("server_timeout", ACTION_SECONDS)
        self._log_start = 0
        try:
            super().__init__(*args, **kwargs)
        except BaseException as err:
            failure = self._as_sim_failure(err, "starting")
            self._kill_child()
            if failure is not None:
                raise failure from None
            raise

    def _build_server(self, host, port, width, height):
        if self.server is None and self.server_class is FifoServer:
            self.server = WatchedFifoServer(width=width, height=height, timeout=self.server_timeout,
                                            depth_format=self.depth_format, add_depth_noise=self.add_depth_noise)
        super()._build_server(host, port, width, height)

    def unity_command(self, width, height, headless):
        """ai2thor's command, except that a local executable's path stays whole: ai2thor splits the
        command line with shlex, which would cut a path holding a blank or a quote."""
        if not isinstance(self._build, ExternalBuild):
            return super().unity_command(width, height, headless)
        path = self._build.executable_path
        self._build.executable_path = "executable"
        try:
            return [path] + super().unity_command(width, height, headless)[1:]
        finally:
            self._build.executable_path = path

    def _start_unity_thread(self, env, width, height, server_params, image_name):
        """ai2thor's launch, noting where this child's lines begin in the shared log, then the watchdog."""
        try:
            self._log_start = os.path.getsize(self._log_path())
        except OSError:
            self._log_start = 0
        super()._start_unity_thread(env, width, height, server_params, image_name)
        if isinstance(self.server, WatchedFifoServer):
            threading.Thread(target=watch_child, args=(self.server, self.server.unity_proc, self.server_start_timeout),
                             daemon=True, name="simulator-watchdog").start()

    def _log_path(self):
        return os.path.join(self.log_dir, "unity.log")

    def _kill_child(self):
        server = getattr(self, "server", None)
        if server is None:
            return
        proc = getattr(server, "unity_proc", None)
        server.stop()
        if proc is not None:
            proc.wait()

    def _explained(self, err, doing):
        """`err` with what the Controller was doing and the last lines this child wrote to its log."""
        if err.doing:   # explained already, by the step that failed inside the constructor
            return err
        tail = log_tail(self._log_path(), self._log_start)
        last = f"; {self._log_path()} ends: {tail}" if tail else ""
        return type(err)(f"{err} while {doing}{last}", f"{err.cause} while {doing}", doing)

    def _as_sim_failure(self, err, doing):
        """The explained SimExited behind `err` (itself, a broken pipe to a dead child, or the plain
        RuntimeError / TimeoutError that Controller.step raises over a failed read), or None when `err`
        is not the simulator's failure."""
        if isinstance(err, SimExited):
            return self._explained(err, doing)
        if isinstance(err, BrokenPipeError):
            server = getattr(self, "server", None)
            return self._explained(sim_exited(getattr(server, "unity_proc", None), getattr(server, "note", "")), doing)
        if type(err) in (RuntimeError, TimeoutError) and isinstance(err.__context__, SimExited):
            return self._explained(err.__context__, doing)
        return None

    def _watched(self, call, doing):
        proc = getattr(self.server, "unity_proc", None)
        if proc is not None and (proc.poll() is not None or getattr(self.server, "stopped", False)):
            raise self._explained(sim_exited(proc, getattr(self.server, "note", "")), doing)
        try:
            return call()
        except (SimExited, RuntimeError, TimeoutError, BrokenPipeError) as err:
            failure = self._as_sim_failure(err, doing)
            if failure is not None:
                raise failure from None
            raise

    def step(self, action=None, **action_args):
        name = action.get("action") if isinstance(action, dict) else action
        return self._watched(lambda: super(WatchedController, self).step(action, **action_args), f"running {name}")

    def reset(self, scene=None, **init_params):
        return self._watched(lambda: super(WatchedController, self).reset(scene, **init_params), f"resetting to {scene}")


def house_controller(**kwargs):
    """A WatchedController running the built-in house (`python -m house.fifo`) over THOR's FIFO
    protocol; keyword arguments are the Controller's (scene, width, height, renderDepthImage, ...)."""
    kwargs.setdefault("local_executable_path", fifo.executable_path())
    kwargs.setdefault("x_display", "0")
    kwargs.setdefault("server_start_timeout", START_SECONDS)
    return WatchedController(**kwargs)


BACKENDS = ("inprocess", "fifo", "unity")
AI2THOR_VERSION = "5.0.0"


def unity_missing():
    """Why Unity AI2-THOR cannot run here ('' when it can): ai2thor keeps its downloaded Unity builds in
    ~/.ai2thor/releases, and the Linux build needs an X server (DISPLAY)."""
    releases = Path.home() / ".ai2thor" / "releases"
    builds = [d for d in releases.glob("thor-*") if d.is_dir()] if releases.is_dir() else []
    if not builds:
        return "no Unity AI2-THOR build in ~/.ai2thor/releases"
    if not os.environ.get("DISPLAY") and not any("CloudRendering" in d.name for d in builds):
        return "no X server (DISPLAY is unset) for the Linux64 build"
    return ""


def open_backend(backend, width, height, camera=ALFRED_CAMERA, look=DEFAULT_LOOK, action_seconds=ACTION_SECONDS):
    """(controller, hints) for an ALFRED evaluation: 'inprocess' -> (None, True), EpisodeEnv builds a
    sim.House; 'fifo' -> the built-in house behind the real Controller; 'unity' -> Unity AI2-THOR
    (ai2thor 5.0's own build, which needs a GPU and an X server). Both Controllers get ALFRED's camera;
    the house also takes ALFRED's camera height (`cameraY`, which THOR 5.0's Initialize lacks).
    `hints`: whether SetObjectPoses may carry the house's receptacle and id hints. `look` ("plain" or
    "varied") goes to the built-in house as an Initialize key; Unity THOR draws its own (its
    RandomizeMaterials and RandomizeLighting vary it) and is not told.
    `action_seconds`: the deadline of each answer, after which the simulator is killed (SimTimeout)."""
    if backend == "inprocess":
        return None, True
    settings = dict(scene="FloorPlan1", width=width, height=height, fieldOfView=camera.fov, gridSize=camera.grid,
                    visibilityDistance=camera.visibility_distance, renderDepthImage=True, renderInstanceSegmentation=True,
                    server_timeout=action_seconds)
    if backend == "fifo":
        return house_controller(cameraY=camera.camera_height, look=look, **settings), True
    if backend == "unity":
        missing = unity_missing()
        if missing:
            raise SystemExit(f"--backend unity: {missing}. On a machine with a GPU and an X server: pip install "
                             f"ai2thor=={AI2THOR_VERSION}, run `python -c \"from ai2thor.controller import Controller; "
                             "Controller(scene='FloorPlan1').stop()\"` once (it downloads the Unity build), then rerun")
        return WatchedController(**settings), False
    raise ValueError(f"unknown backend '{backend}' (choose {', '.join(BACKENDS)})")


# ---------------------------------------------------------------------------------------------
# python -m house.controller compare PATH [--sample 50]: the fidelity figure, episode by episode.
def compare(path, sample=50, seed=0, size=300, backends=("inprocess", "fifo")):
    """Expert replay of the same fixed sample on two backends; returns (records per backend, the
    indices of the episodes whose records differ)."""
    from house import alfred, episode
    episodes, _ = alfred.load_episodes(path, quiet=True)
    episodes = alfred.fixed_sample(episodes, sample, seed) if sample else episodes
    records = {b: episode.replay_expert(episodes, size, size, log=None, backend=b)[0] for b in backends}
    first, second = (records[b] for b in backends)
    differ = [k for k, (a, b) in enumerate(zip(first, second)) if a != b] + list(range(min(len(first), len(second)), max(len(first), len(second))))
    return records, differ


def main(argv=None):
    import argparse
    parser = argparse.ArgumentParser(description="Compare expert replay on two backends, episode by episode.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("compare", help="replay a fixed sample in-process and through the Controller (fifo)")
    p.add_argument("path", help="ALFRED episodes (.jsonl[.gz] or a json_2.1.0 folder)")
    p.add_argument("--sample", type=int, default=50, help="fixed sample size (0: all; default: %(default)s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", type=int, default=300)
    args = parser.parse_args(argv)
    records, differ = compare(args.path, args.sample, args.seed, args.size)
    for backend, recs in records.items():
        print(f"{backend}: {sum(r['success'] for r in recs)}/{len(recs)} succeeded")
    n = len(records["inprocess"])
    print(f"per-episode records identical: {n - len(differ)}/{n}" + (f"; differ: {differ}" if differ else ""))
    return 1 if differ else 0


if __name__ == "__main__":
    raise SystemExit(main())
