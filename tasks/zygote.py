"""A fork server ("zygote") for stage processes: the heavy libraries are imported once per pipeline, not per stage.

`gift pipeline` starts one (`zygote_server`) and exports its Unix socket as $GIFT_ZYGOTE. Every
`python -m tasks.cli ...` that `dvc repro` starts then hands its argv, cwd, environment and stdio to it
(`run_in_zygote`), and the zygote forks a child that runs the normal CLI and reports the exit status back.
The zygote imports third-party libraries only; the project's modules (gift_core, tasks, flows) are imported
fresh in each child, so an edit between stages is never stale. With no reachable zygote, or an environment
that the libraries would have read differently at import, a stage runs in its own process, as without one.
Stdlib only: the client side runs before typer or gift_core is imported.
"""

from __future__ import annotations

import atexit
import gc
import importlib
import json
import os
import select
import signal
import socket
import sys
import threading
import traceback
from contextlib import contextmanager

ENV_VAR = "GIFT_ZYGOTE"
STOP_GRACE_SECONDS = 20   # a stopped stage's exit handlers get this long, then its group gets SIGKILL
PROJECT = ("gift_core", "tasks", "flows", "lerobot_policy_gift")
# what the stages import at module level (and `gift info`), measured: about 10 s of CPU per process
PRELOAD = ("numpy", "torch", "torchvision.models", "safetensors.torch", "PIL.Image", "mujoco", "gymnasium",
           "matplotlib.pyplot", "pandas", "pyarrow.parquet", "yaml", "tqdm.auto", "typer", "pydantic",
           "prefect", "prefect.flow_engine", "prefect.task_runners", "prefect.cache_policies", "mlflow",
           "lerobot.datasets.lerobot_dataset", "lerobot.datasets.factory", "lerobot.policies.factory",
           "diffusers.pipelines.flux.pipeline_flux_fill", "diffusers.training_utils", "peft", "imageio.v2")
# environment that the preloaded libraries (or the interpreter) read when they load
IMPORT_TIME_ENV = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "HF_", "TRANSFORMERS_", "PREFECT_", "MLFLOW_", "OMP_",
                   "MKL_", "OPENBLAS_", "GIFT_", "PYTHON", "VIRTUAL_ENV", "LD_", "CUDA_", "JE_ARROW_")


def fingerprint(environ) -> dict:
    """What must match between the zygote and a client for a forked child to act as a fresh process would."""
    return {"python": [sys.executable, sys.prefix, str(sys.flags), sys.warnoptions, sys._xoptions],
            "env": {k: v for k, v in sorted(environ.items()) if k.startswith(IMPORT_TIME_ENV) and k != ENV_VAR}}


def differences(ours: dict, theirs: dict) -> list[str]:
    keys = set(ours["env"]) | set(theirs["env"])
    return ([] if ours["python"] == theirs["python"] else ["python"]) + sorted(
        k for k in keys if ours["env"].get(k) != theirs["env"].get(k))


# ---- the client: a stage process started by dvc

def run_in_zygote() -> None:
    """Run this process's command in the zygote and exit with its status; return if there is none to use."""
    from tasks.lifetime import die_with_parent

    if "run-stage" in sys.argv:
        die_with_parent(signal.SIGTERM)   # dvc gone (its pipeline killed): stop as if dvc had been stopped
    path = os.environ.get(ENV_VAR)
    if not path:
        return
    conn = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)   # message boundaries, fds, EOF on death

    def send(signum: int) -> None:
        try:
            conn.send(f"signal {signum}".encode())
        except OSError:
            pass

    def forward(signum, frame):   # to the child's process group (the stage and its workers), as dvc meant
        send(signum)
        if not escalation.is_alive():   # a stage that its exit handlers hang (a Prefect server gone) gets SIGKILL
            escalation.start()

    escalation = threading.Timer(STOP_GRACE_SECONDS, send, args=(signal.SIGKILL,))
    escalation.daemon = True

    request = {"argv": sys.argv, "cwd": os.getcwd(), "env": dict(os.environ), "path": sys.path,
               "fingerprint": fingerprint(os.environ)}
    previous = {}
    try:
        conn.connect(path)
        socket.send_fds(conn, [json.dumps(request).encode()], [0, 1, 2])
        # from here on a signal is forwarded; before, it killed us, and a child notices that (watch_client)
        previous = {sig: signal.signal(sig, forward) for sig in (signal.SIGTERM, signal.SIGINT)}
        reply = conn.recv(4096).decode()   # waits while a fresh zygote is still importing
    except OSError:
        reply = ""
    if not reply.startswith("started"):   # no zygote (stale path, pipeline gone) or it declined
        if reply:
            print(f"zygote: {reply}; running in this process", file=sys.stderr)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        conn.close()
        return
    reply = conn.recv(4096).decode()
    if not reply.startswith("exit "):
        print("zygote: lost the stage process", file=sys.stderr)
        sys.exit(1)
    code = os.waitstatus_to_exitcode(int(reply.split()[1]))
    if code < 0:   # killed by a signal: die of the same one, so dvc sees what it would have seen
        signal.signal(-code, signal.SIG_DFL)
        os.kill(os.getpid(), -code)
    sys.exit(code)


# ---- the zygote

def serve(path: str):
    """Preload, then fork one child per request on `path`. Returns (connection, request) only in a child."""
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    listener.bind(path)
    listener.listen(64)   # before the slow preload: early stages wait for it instead of importing everything too
    expected = fingerprint(os.environ)
    preload()
    wake, wake_up = socket.socketpair()   # a child's exit (SIGCHLD) wakes select() through this pair
    wake_up.setblocking(False)
    signal.set_wakeup_fd(wake_up.fileno())
    signal.signal(signal.SIGCHLD, lambda signum, frame: None)
    counts = {"forked": 0, "declined": 0}

    def stop(*_):
        declined = (f"; {counts['declined']} started their own interpreter (their import-time environment "
                    "differed)") if counts["declined"] else ""
        print(f"zygote: {counts['forked']} stage process(es) started with torch & co. already imported{declined}",
              file=sys.stderr)
        sys.exit(0)

    signal.signal(signal.SIGTERM, stop)   # the pipeline's end
    parent, children = os.getppid(), {}   # children: pid -> its client's connection
    while os.getppid() == parent:   # the pipeline is gone (even killed -9): so are we
        ready, _, _ = select.select([listener, wake], [], [], 1.0)
        if wake in ready:
            wake.recv(512)
        if listener in ready:
            conn, request = receive(listener, expected)
            counts["declined" if request is None else "forked"] += 1
            if request is not None:
                sys.stdout.flush()   # nothing of ours may land in a child's output
                sys.stderr.flush()
                pid = os.fork()
                if pid == 0:
                    for sock in (listener, wake, wake_up, *children.values()):
                        sock.close()
                    signal.set_wakeup_fd(-1)
                    for sig in (signal.SIGCHLD, signal.SIGTERM):
                        signal.signal(sig, signal.SIG_DFL)
                    return conn, request
                for fd in request["fds"]:
                    os.close(fd)
                tell(conn, "started")
                children[pid] = conn
        while children:   # reap: each exit status goes to that child's client
            pid, status = os.waitpid(-1, os.WNOHANG)
            if not pid:
                break
            tell(children.pop(pid), f"exit {status}")
    stop()


def tell(conn: socket.socket, message: str, close: bool = False) -> None:
    try:
        conn.send(message.encode())
    except OSError:   # the client is gone
        pass
    if close or message.startswith("exit"):
        conn.close()


def preload() -> None:
    """Import the heavy libraries without running anything: no thread, no torch op, so forking stays safe."""
    os.environ["OMP_NUM_THREADS"] = os.environ.get("GIFT_TORCH_THREADS", "1")   # as tasks.cli does before torch
    os.environ["JE_ARROW_MALLOC_CONF"] = "background_thread:false"   # pyarrow's allocator would start a thread
    for name in PRELOAD:
        try:
            __import__(name)
        except Exception as error:   # an optional library missing: its stages import it themselves
            print(f"zygote: not preloaded: {name} ({error})", file=sys.stderr)
    stale = [name for name in sys.modules if name.split(".")[0] in PROJECT and name != "tasks"]
    threads = os.listdir("/proc/self/task") if os.path.isdir("/proc/self/task") else ["main"]
    assert not stale and len(threads) == 1, f"zygote not fork-safe: project modules {stale}, threads {threads}"
    gc.freeze()   # the preloaded objects: a child's garbage collections no longer touch (and copy) their pages


def receive(listener: socket.socket, expected: dict):
    """Accept one client; returns (connection, request), or (None, None) after telling it to run itself."""
    conn, _ = listener.accept()
    conn.settimeout(10)   # a client sends at once; a stuck one must not block the others
    fds = []
    try:
        message, fds, _, _ = socket.recv_fds(conn, 1 << 20, 3)
        request = json.loads(message)
        differ = differences(expected, request["fingerprint"]) + ([] if len(fds) == 3 else ["stdio"])
    except (OSError, ValueError, KeyError) as error:
        differ = [f"a bad request ({error})"]
    if differ:
        for fd in fds:
            os.close(fd)
        tell(conn, f"import-time environment differs: {', '.join(differ)}", close=True)
        return None, None
    conn.settimeout(None)
    return conn, {**request, "fds": fds}


def run_child(conn: socket.socket, request: dict) -> None:
    """In the forked child: become the client's process, then run the CLI (its SystemExit ends us)."""
    os.setpgrp()   # a group of its own: the client's signals and a lost client reach the stage's workers too
    for target, fd in enumerate(request["fds"]):
        os.dup2(fd, target)
        os.close(fd)
    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    sys.argv, sys.path[:] = request["argv"], request["path"]
    # streams buffered as a fresh interpreter would buffer them (line-buffered on a terminal)
    sys.stdin = sys.__stdin__ = open(0, closefd=False)
    sys.stdout = sys.__stdout__ = open(1, "w", closefd=False)
    sys.stderr = sys.__stderr__ = open(2, "w", buffering=1, closefd=False, errors="backslashreplace")
    for name in [name for name in sys.modules if name.split(".")[0] in PROJECT]:
        del sys.modules[name]   # `tasks` (the zygote's package) is imported again, from today's files
    if "numpy" in sys.modules:   # its global RNG would repeat in every child (`random` reseeds itself at fork)
        sys.modules["numpy"].random.seed()
    if "torch" in sys.modules:   # so would torch's: a fresh seed on every device, as a new process has
        sys.modules["torch"].seed()
    importlib.invalidate_caches()
    threading.Thread(target=watch_client, args=(conn,), daemon=True).start()
    try:
        from tasks.cli import app

        app()
        code = 0
    except SystemExit as stop:
        code = exit_code(stop.code)
    except BaseException:
        traceback.print_exc()
        code = 1
    exit_now(code)


def exit_code(code) -> int:
    """SystemExit's argument as the interpreter reads it: None is 0, any other non-int is printed and is 1."""
    if code is None or isinstance(code, int):
        return code or 0
    print(code, file=sys.stderr)
    return 1


def exit_now(code: int) -> None:
    """What interpreter shutdown does that a stage can see (non-daemon threads joined, atexit handlers: the
    rollout workers terminated, MLflow's run ended; stdio flushed), then _exit: tearing down every preloaded
    module would touch, and so copy, the zygote's whole heap (measured: 10 s of a 0.6 s `run-stage`)."""
    threading._shutdown()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    os._exit(code)


def watch_client(conn: socket.socket) -> None:
    """Forwarded signals go to our whole group; the client's connection closing means it was killed (kill -9
    of dvc's group), and the zygote gone means the pipeline is: then the stage and its workers die at once, so
    nothing writes after DVC is gone."""
    zygote = os.getppid()
    while True:
        if not select.select([conn], [], [], 1.0)[0]:
            if os.getppid() != zygote:
                os.killpg(0, signal.SIGKILL)
            continue
        message = conn.recv(64).decode()
        os.killpg(0, int(message.split()[1]) if message else signal.SIGKILL)


def start_zygote(path: str, **options):
    """`python -m tasks.zygote PATH`, returned once it listens (it preloads after that: clients wait for it)."""
    import subprocess   # here, not at the top: the client side stays small
    import time

    process = subprocess.Popen([sys.executable, "-m", "tasks.zygote", path], stdin=subprocess.DEVNULL, **options)
    deadline = time.time() + 60
    while not os.path.exists(path) and process.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    return process


@contextmanager
def zygote_server():
    """A zygote for the duration, exported as $GIFT_ZYGOTE; none if that is already set (empty: turned off)."""
    if ENV_VAR in os.environ:
        yield os.environ[ENV_VAR]
        return
    import tempfile

    folder = tempfile.mkdtemp(prefix="gift-zygote-")
    path = os.path.join(folder, "socket")
    # a session of its own: a Ctrl-C reaches the stages through dvc and their clients, not the zygote
    process = start_zygote(path, start_new_session=True)
    os.environ[ENV_VAR] = path
    try:
        yield path
    finally:
        os.environ.pop(ENV_VAR, None)
        process.terminate()
        process.wait(timeout=30)
        os.unlink(path) if os.path.exists(path) else None
        os.rmdir(folder)


if __name__ == "__main__":
    run_child(*serve(sys.argv[1]))
