"""The Dask runner: one scene task per scene on a Dask distributed cluster.

The order of work, resume, progress, failures and the index are
``runner.run_build``'s, as for the local runner; this module only executes
scene tasks on a cluster:

* ``connect("tcp://HOST:PORT")`` joins an existing scheduler, and
  ``connect("tls://HOST:PORT")`` joins one over TLS with Dask's own security
  settings (``distributed.comm.tls.*`` in Dask's configuration: the CA file
  and this client's certificate and key; ``distributed.Security()`` reads
  them); ``connect("local", workers)`` starts a ``LocalCluster`` of ``workers``
  single-threaded worker processes. Each scene task runs with one numba
  thread, so that workers never oversubscribe the cores.
* One task per scene, keyed ``scene-000123-<build id>`` (dataset and folder), submitted with
  ``pure=False`` and kept referenced until it is done; a bounded window of
  scenes is in flight, topped up as scenes finish. Workers write the
  scene's files straight into the output folder (a shared filesystem on a
  real cluster) and return only the small record ``build_scene`` makes.
* A task that raises is retried (``retries``), then recorded as failed with
  its traceback. A worker that dies (killed, out of memory) is survived: the
  scheduler reruns its tasks elsewhere, and gives up on a scene, as
  ``KilledWorker``, only after it was running on more than
  ``WORKER_DEATHS_ALLOWED`` dying workers. Writes are atomic, so a rerun task is idempotent.

For an existing cluster, its scheduler's own ``distributed.scheduler.
allowed-failures`` setting applies (see docs/scale-out.md).
"""
from __future__ import annotations

import contextlib
import functools
import hashlib
import itertools
import logging
import re

from datagen.dataset.index import dumps
from datagen.pipeline.output import identity
from datagen.pipeline.runner import BuildSummary, SceneFailure, build_scene_task, describe_failure, run_build
from datagen.pipeline.scene_job import BuildJob
from datagen.pipeline.shard import Shard
from datagen.errors import UserError

#: Extra attempts for a scene task that raises.
RETRIES = 2
#: Worker deaths a scene may be involved in; one more and it is given up (LocalCluster).
#: Above Dask's default of 3: a dying worker also takes the innocent tasks
#: queued on it, and a scene is cheap to rerun.
WORKER_DEATHS_ALLOWED = 5
#: Scenes kept submitted per worker thread, and at least this many in all (workers may join later).
IN_FLIGHT_PER_THREAD = 4
MIN_IN_FLIGHT = 32
_ADDRESS = re.compile(r"^(tcp|tls)://[^\s/:]+:\d+$")


@contextlib.contextmanager
def connect(scheduler: str, workers: int = 2):
    """A ``distributed.Client`` for ``scheduler``: ``"local"``, ``"tcp://HOST:PORT"`` or ``"tls://HOST:PORT"``."""
    import dask
    from distributed import Client, LocalCluster, Security

    if scheduler == "local":
        # The scheduler reads allowed-failures when it starts. Its HTTP server takes any free
        # port (another cluster may hold the default). silence_logs: workers log every failed
        # attempt, and the build reports each failed scene once instead.
        with dask.config.set({"distributed.scheduler.allowed-failures": WORKER_DEATHS_ALLOWED}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=logging.CRITICAL)
        with cluster, Client(cluster) as client:
            yield client
        return
    if not _ADDRESS.match(scheduler):
        raise UserError(f"--scheduler {scheduler!r}: give tcp://HOST:PORT or tls://HOST:PORT of a running "
                        "Dask scheduler, or 'local' to start a cluster on this machine")
    security = Security()  # distributed.comm.tls.* and require-encryption from Dask's configuration
    if scheduler.startswith("tls://") and not security.tls_ca_file:
        raise UserError(f"--scheduler {scheduler}: TLS needs Dask's security settings; set "
                        "distributed.comm.tls.ca-file (and .client.cert, .client.key) in a Dask config "
                        "file or as DASK_DISTRIBUTED__COMM__TLS__CA_FILE etc. (docs/scale-out.md)")
    try:
        client = Client(scheduler, timeout="15s", security=security)
    except (OSError, TimeoutError) as exc:
        raise UserError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there ({exc}); start "
                        "one (dask scheduler; dask worker ADDRESS) or use --scheduler local") from None
    with client:
        yield client


def build_distributed(job: BuildJob, scenes: int, client, shard: Shard | None = None,
                      progress: bool = True, retries: int = RETRIES, checksums: bool = True,
                      adopt: bool = False, rescan: bool = False) -> BuildSummary:
    """Build scenes ``0 .. scenes-1`` of ``job`` (or ``shard``'s share) on ``client``'s cluster.

    ``checksums``, ``adopt`` and ``rescan`` are ``runner.run_build``'s.
    """
    return run_build(job, scenes, functools.partial(_run_on_cluster, client=client, retries=retries),
                     shard=shard, progress=progress, checksums=checksums, adopt=adopt,
                     rescan=rescan)


def scene_key(job: BuildJob, index: int) -> str:
    """The task key of scene ``index``: distinct per scene, dataset and output folder.

    The folder is part of it: two builds of one dataset into two folders on
    one cluster must not share a task, since the task writes the files.
    """
    build_id = hashlib.sha256(dumps({**identity(job), "out": job.out}).encode("utf-8")).hexdigest()[:12]
    return f"scene-{index:06d}-{build_id}"


def _run_on_cluster(job, indices, fault, client, retries, progress=None):
    """Yield (index, record dict | SceneFailure) as scene tasks finish on the cluster.

    ``progress`` is not called: Dask workers report whole scenes (the build's bar
    advances by a scene's variants when it finishes).

    At most ``_in_flight(client)`` scenes are on the scheduler at a time; each
    finished scene makes room for the next. A 100,000-scene build then never
    holds 100,000 tasks (and their pickled jobs) on the scheduler.
    """
    from distributed import as_completed

    remaining = iter(indices)
    # Each future is held here until its scene is handled (a future that is garbage-collected is
    # cancelled), then dropped, so the scheduler forgets the result: were a worker to die later,
    # the scenes it had finished are not recomputed.
    pending = {}

    def submit(count):
        futures = []
        for index in itertools.islice(remaining, count):
            future = client.submit(_scene_task, job, index, fault, key=scene_key(job, index),
                                   pure=False, retries=retries)
            pending[future.key] = (future, index)
            futures.append(future)
        return futures

    # with_results: each record is fetched as soon as its task finishes, while the worker holding
    # it is alive. loop: this client's, not the default client's (the latest one made in this
    # process, which may be another cluster's: waiting on that loop never ends).
    finished = as_completed(submit(_in_flight(client)), loop=client.loop, with_results=True,
                            raise_errors=False)
    try:
        for future, result in finished:
            _, index = pending.pop(future.key)
            if future.status == "finished":
                outcome = result
            elif future.status == "error":
                outcome = describe_failure(future.exception(), future.traceback())
            else:  # cancelled, e.g. by another client of the same scheduler
                outcome = SceneFailure(f"the scheduler reports the task {future.status}; rerun to resume")
            for new_future in submit(1):
                finished.add(new_future)
            yield index, outcome
    finally:
        client.cancel([future for future, _ in pending.values()])


def _in_flight(client) -> int:
    """Scenes submitted ahead: enough to keep every worker thread (and late joiners) busy."""
    threads = sum(client.nthreads().values())
    return max(IN_FLIGHT_PER_THREAD * threads, MIN_IN_FLIGHT)


def _scene_task(job, index, fault):
    """A scene task on a Dask worker: one numba thread, since each worker thread runs a scene."""
    import numba

    # Per calling thread, and not through NUMBA_NUM_THREADS: changing that variable in a worker
    # whose numba threads are already running makes numba refuse to compile.
    numba.set_num_threads(1)
    return build_scene_task(job, index, fault)
