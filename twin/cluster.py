"""Independent tasks on a Dask distributed cluster (or in this process): campaigns, evaluations.

`--cluster` takes `local` (a LocalCluster of one worker process per CPU), `local:N` (N worker
processes) or `tcp://HOST:PORT` (a running `dask scheduler`, used only when the user names
it). A local cluster binds 127.0.0.1 only: scheduler, workers and nannies listen on the
loopback and the dashboard is off. Workers run only code the user installed: functions go
by reference (module and name), so every worker needs this project installed (docs/campaign.md).

`map_tasks` runs one function over items, with or without a cluster, and shows tasks done and
failed: a failed task is retried once, then reported by key while the rest completes. Large
inputs shared by every task (`shared=`) are scattered to the workers once, not per task.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import signal
import sys
import threading
import uuid
from collections.abc import Callable, Hashable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robots.errors import InputError
from twin.progress import plain_mode

LOOPBACK = "127.0.0.1"
_PROJECT_ROOT = str(Path(__file__).resolve().parent.parent)  # for local workers' sys.path
_REMOTE = re.compile(r"tcp://(?P<host>[A-Za-z0-9.\-]+|\[[0-9A-Fa-f:]+\]):(?P<port>\d{1,5})")


class ClusterError(InputError):
    """A bad --cluster value, or a scheduler that cannot be reached."""


class TaskFailures(RuntimeError):
    """Tasks that failed twice (first try and one retry); the others completed."""

    def __init__(self, failures: dict[Hashable, str], what: str = "tasks", label: str = "") -> None:
        self.failures = dict(failures)
        lines = [f"  {label} {k}: {msg}".replace("   ", "  ") for k, msg in failures.items()]
        head = f"{len(failures)} {what} failed after a retry (the others completed):"
        super().__init__("\n".join([head, *lines]))


@dataclass(frozen=True)
class ClusterSpec:
    """What `--cluster` named: a local cluster of `workers` processes, or a remote scheduler."""

    kind: str  # "local" or "remote"
    workers: int = 0
    address: str = ""

    def __str__(self) -> str:
        return self.address if self.kind == "remote" else f"local:{self.workers}"


def parse_cluster(text: str) -> ClusterSpec:
    """`local`, `local:N` (N >= 1) or `tcp://HOST:PORT`; anything else is a ClusterError."""
    text = text.strip()
    if text == "local":
        return ClusterSpec("local", os.cpu_count() or 1)
    if text.startswith("local:"):
        n = text[len("local:") :]
        if not n.isdigit() or int(n) < 1:
            raise ClusterError(f"--cluster {text}: expected local:N with N a worker count >= 1")
        return ClusterSpec("local", int(n))
    m = _REMOTE.fullmatch(text)
    if m and 1 <= int(m["port"]) <= 65535:
        return ClusterSpec("remote", address=text)
    raise ClusterError(
        f"--cluster {text!r}: expected local, local:N or tcp://HOST:PORT "
        "(the address `dask scheduler` prints)"
    )


@dataclass
class Cluster:
    """An open cluster: the Dask client and whether its workers share this machine's files."""

    spec: ClusterSpec
    client: Any  # distributed.Client
    _local: Any = field(default=None, repr=False)  # the LocalCluster we started, if any
    shared: bool | None = None  # do workers see our folders? None: local yes, remote probed

    @property
    def workers(self) -> int:
        return len(self.client.scheduler_info(n_workers=-1)["workers"])

    def sees_folder(self, folder: str | Path) -> bool:
        """Whether every worker sees `folder` as this process does (a local cluster always):
        a token file written here must be readable there under the same path."""
        if self.shared is not None:
            return self.shared
        if self.spec.kind == "local":
            return True
        folder = Path(folder).resolve()
        folder.mkdir(parents=True, exist_ok=True)
        token = uuid.uuid4().hex
        probe = folder / f".cluster-probe-{token}"
        probe.write_text(token)
        try:
            seen = self.client.run(_reads_token, str(probe), token)
        finally:
            probe.unlink(missing_ok=True)
        return bool(seen) and all(seen.values())


def _reads_token(path: str, token: str) -> bool:
    try:
        return Path(path).read_text() == token
    except OSError:
        return False


@contextlib.contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt while the cluster is open, so `finally` closes it
    (and its worker processes) instead of the process dying with children left behind."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    old = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _start_local(workers: int) -> Any:
    from distributed import LocalCluster

    path = os.pathsep.join(p for p in (_PROJECT_ROOT, os.environ.get("PYTHONPATH", "")) if p)
    env = {"PYTHONPATH": path, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    return LocalCluster(
        n_workers=workers,
        threads_per_worker=1,  # one task per process: the runs are CPU-bound numpy
        processes=True,
        host=LOOPBACK,
        scheduler_port=0,
        dashboard_address=f"{LOOPBACK}:0",  # its HTTP server (health, no bokeh): loopback
        worker_dashboard_address=None,
        silence_logs=logging.CRITICAL,  # failures are reported by task key instead
        env=env,
    )


@contextlib.contextmanager
def open_cluster(spec: str | ClusterSpec, timeout_s: float = 10.0) -> Iterator[Cluster]:
    """Start a local cluster (loopback only) or connect to the named scheduler; closed on exit,
    Ctrl-C and SIGTERM included (a local cluster's worker processes end with it)."""
    if isinstance(spec, str):
        spec = parse_cluster(spec)
    from distributed import Client

    with _terminate_as_interrupt():
        local = client = None
        try:
            if spec.kind == "local":
                local = _start_local(spec.workers)
                client = Client(local)
            else:
                try:
                    client = Client(spec.address, timeout=timeout_s)
                except (OSError, TimeoutError) as e:
                    raise ClusterError(
                        f"--cluster {spec.address}: no scheduler answered within {timeout_s:g} s "
                        f"({type(e).__name__}); start one with `dask scheduler`"
                    ) from e
            yield Cluster(spec, client, local)
        finally:
            if client is not None:
                client.close()
            if local is not None:
                local.close()


# ---------------------------------------------------------------- progress


class _Progress:
    """Tasks done and failed: a tqdm bar on a terminal, one line per finished task otherwise
    (a log file or CI output gets readable lines, not carriage returns)."""

    def __init__(self, total: int, desc: str, enabled: bool, unit: str) -> None:
        self.total, self.desc, self.done, self.failed = total, desc, 0, 0
        self.bar = None
        self.lines = enabled and plain_mode()  # --quiet or not a terminal
        if enabled and not self.lines:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=desc, unit=unit)

    def step(self, key: Hashable, ok: bool, note: str = "") -> None:
        self.done += ok
        self.failed += not ok
        if self.bar is not None:
            self.bar.set_postfix(failed=self.failed, refresh=False)
            self.bar.update(1)
        elif self.lines:
            state = "done" if ok else f"FAILED ({note})"
            print(
                f"{self.desc}: {self.done + self.failed}/{self.total} "
                f"({self.done} done, {self.failed} failed) {key} {state}",
                file=sys.stderr,
                flush=True,
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# ---------------------------------------------------------------- mapping


@dataclass
class Mapped:
    """What map_tasks returns: results by key in the items' order, failures by key."""

    results: dict[Hashable, Any]
    failures: dict[Hashable, str]

    def values(self, what: str = "tasks") -> list[Any]:
        """The results in the items' order; TaskFailures if any task failed."""
        if self.failures:
            raise TaskFailures(self.failures, what)
        return list(self.results.values())


def _describe(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}".splitlines()[0][:300]


def _call(fn: Callable[..., Any], item: Any, shared: dict[str, Any]) -> Any:
    return fn(item, **shared)


def map_tasks(
    fn: Callable[..., Any],
    items: Sequence[Any],
    *,
    keys: Sequence[Hashable] | None = None,
    cluster: Cluster | None = None,
    shared: dict[str, Any] | None = None,
    retries: int = 1,
    progress: bool = False,
    desc: str = "tasks",
    unit: str = "task",
    on_result: Callable[[Hashable, Any], None] | None = None,
) -> Mapped:
    """`fn(item, **shared)` for every item, as Dask tasks on `cluster` or here (None).

    `fn` must be a module-level function (workers import it by name). `shared` values are
    sent once (scattered to every worker), not with each task. A task that raises is run again
    up to `retries` times, then reported in `failures` under its key (default: the index)
    while the others complete. `on_result(key, value)` runs here as each task finishes
    (completion order), e.g. to write its output and record it for resume.
    """
    keys = list(range(len(items))) if keys is None else list(keys)
    if len(keys) != len(items) or len(set(keys)) != len(keys):
        raise ValueError("map_tasks: keys must be unique, one per item")
    shared = dict(shared or {})
    bar = _Progress(len(items), desc, progress, unit)
    done: dict[Hashable, Any] = {}
    failures: dict[Hashable, str] = {}

    def finish(key: Hashable, value: Any) -> None:
        if on_result is not None:
            on_result(key, value)
        done[key] = value
        bar.step(key, True)

    try:
        if cluster is None:
            _map_here(fn, items, keys, shared, retries, finish, failures, bar)
        else:
            _map_cluster(cluster, fn, items, keys, shared, retries, finish, failures, bar)
    finally:
        bar.close()
    return Mapped({k: done[k] for k in keys if k in done}, failures)


def _map_here(fn, items, keys, shared, retries, finish, failures, bar) -> None:
    for key, item in zip(keys, items, strict=True):
        for attempt in range(retries + 1):
            try:
                value = fn(item, **shared)
            except Exception as e:  # reported by key; the other items still run
                if attempt == retries:
                    failures[key] = _describe(e)
                    bar.step(key, False, failures[key])
                continue
            finish(key, value)
            break


def _map_cluster(cluster, fn, items, keys, shared, retries, finish, failures, bar) -> None:
    from distributed import as_completed

    client = cluster.client
    # one scatter per shared value (wrapped so a list or dict goes as one object)
    scattered = {
        name: client.scatter([value], broadcast=True, hash=False)[0]
        for name, value in shared.items()
    }
    tag = uuid.uuid4().hex[:8]
    futures = {
        client.submit(
            _call, fn, item, scattered, key=f"{fn.__name__}-{tag}-{i}", retries=retries, pure=False
        ): key
        for i, (key, item) in enumerate(zip(keys, items, strict=True))
    }
    try:
        for fut in as_completed(list(futures)):
            key = futures.pop(fut)
            if fut.status == "error":
                failures[key] = _describe(fut.exception())
                bar.step(key, False, failures[key])
            else:
                finish(key, fut.result())
            fut.release()
    finally:
        if futures:  # interrupted: nothing left running for this map
            client.cancel(list(futures))
        client.cancel(list(scattered.values()))
