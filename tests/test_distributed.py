"""The Dask runner on a loopback LocalCluster: same bytes as the local build, and faults survived.

One 2-worker cluster serves the whole module (it takes seconds to start).
Faults come from the DATAGEN_FAULT test hook (datagen/pipeline/faults.py),
which the client reads and sends with every task, so the running cluster
needs no restart to inject them.
"""

import signal
import subprocess
import sys
import time

import pytest
from test_build_pipeline import OVERRIDES, SEED, SIZE, alive, cli_args, descendants, digests, file_count

from datagen.pipeline.distributed import build_distributed, connect, scene_key
from datagen.dataset.index import open_index
from datagen.dataset.layout import scene_is_complete
from datagen.pipeline.local import build_local
from datagen.pipeline.recipe import load_recipe
from datagen.pipeline.scene_job import BuildJob
from datagen.dataset.integrity import verify_dataset
from datagen.cli import main

SCENES = 4


def make_job(out):
    return BuildJob(str(out), load_recipe("default", OVERRIDES, size=SIZE), SEED)


@pytest.fixture(scope="module")
def client():
    with connect("local", workers=2) as client:
        yield client


@pytest.fixture
def ready(client):
    """The cluster with both workers up (a test may have killed one; its nanny restarts it)."""
    client.wait_for_workers(2, timeout=60)
    return client


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("local-reference")
    summary = build_local(make_job(out), SCENES, workers=1, progress=False)
    assert summary.built == SCENES and not summary.failures
    return out


def test_dask_build_equals_local_build_byte_for_byte(ready, reference, tmp_path):
    summary = build_distributed(make_job(tmp_path), SCENES, ready, progress=False)
    assert (summary.built, summary.skipped, summary.failures) == (SCENES, 0, {})
    assert digests(tmp_path) == digests(reference)


def test_a_window_smaller_than_the_build_tops_up_and_gives_the_same_bytes(ready, reference, tmp_path,
                                                                         monkeypatch):
    from datagen.pipeline import distributed, faults
    from datagen.pipeline.output import prepare_output

    monkeypatch.setattr(distributed, "IN_FLIGHT_PER_THREAD", 0)
    monkeypatch.setattr(distributed, "MIN_IN_FLIGHT", 2)
    submitted = []
    real_submit = ready.submit
    monkeypatch.setattr(ready, "submit", lambda *a, **k: submitted.append(a[2]) or real_submit(*a, **k))

    job = make_job(tmp_path / "window")
    prepare_output(job.out, job)
    still_submitted = []
    for handled, _ in enumerate(distributed._run_on_cluster(job, list(range(SCENES)), faults.from_environment(),
                                                            ready, retries=0), start=1):
        still_submitted.append(len(submitted) - handled)
    assert sorted(submitted) == list(range(SCENES)) and max(still_submitted) <= 2

    summary = build_distributed(make_job(tmp_path / "whole"), SCENES, ready, progress=False)
    assert summary.built == SCENES and not summary.failures
    assert digests(tmp_path / "whole") == digests(reference)


def test_build_waits_on_its_own_client_while_another_cluster_exists(ready, reference, tmp_path):
    # The latest Client made in a process is Dask's default; the build must not wait on its loop.
    with connect("local", workers=1):
        summary = build_distributed(make_job(tmp_path), SCENES, ready, progress=False)
    assert summary.built == SCENES and not summary.failures
    assert digests(tmp_path) == digests(reference)


def test_task_keys_name_the_scene_the_dataset_and_the_folder(tmp_path):
    job = make_job(tmp_path)
    other_seed = BuildJob(job.out, job.recipe, SEED + 1)
    other_folder = BuildJob(str(tmp_path / "other"), job.recipe, SEED)
    assert scene_key(job, 123).startswith("scene-000123-")
    assert scene_key(job, 123) == scene_key(make_job(tmp_path), 123)
    assert len({scene_key(job, 123), scene_key(job, 124), scene_key(other_seed, 123),
                scene_key(other_folder, 123)}) == 4


def test_worker_killed_mid_build_still_gives_the_complete_dataset(ready, reference, tmp_path,
                                                                  monkeypatch):
    workers_before = set(ready.scheduler_info()["workers"])
    monkeypatch.setenv("DATAGEN_FAULT", "exit-once:1")  # os._exit on scene 1's first attempt
    summary = build_distributed(make_job(tmp_path), SCENES, ready, progress=False)
    assert summary.built == SCENES and not summary.failures
    # The worker really died: the scheduler no longer knows its address.
    assert workers_before - set(ready.scheduler_info()["workers"])
    assert digests(tmp_path) == digests(reference)
    assert verify_dataset(tmp_path).ok


def test_scene_raising_every_time_is_recorded_and_a_rerun_completes_only_it(ready, reference, tmp_path,
                                                                          monkeypatch):
    monkeypatch.setenv("DATAGEN_FAULT", "raise:2")
    summary = build_distributed(make_job(tmp_path), SCENES, ready, progress=False)
    assert summary.built == SCENES - 1 and set(summary.failures) == {2}
    assert "InjectedFault" in summary.failures[2].error and "FAILED scene 2" in summary.format()
    index = open_index(tmp_path)
    assert [index.scene_at(position) for position in range(index.scenes)] == [0, 1, 3]
    [failure] = index.failures
    assert failure["index"] == 2 and "faults.py" in failure["traceback"]
    assert not scene_is_complete(tmp_path, 2)

    monkeypatch.delenv("DATAGEN_FAULT")
    rerun = build_distributed(make_job(tmp_path), SCENES, ready, progress=False)
    assert (rerun.built, rerun.skipped, rerun.failures) == (1, SCENES - 1, {})
    assert digests(tmp_path) == digests(reference)


def test_scene_killing_every_worker_is_given_up_as_killed_worker_and_the_rest_complete(tmp_path, monkeypatch):
    # A cluster of its own: this test kills every worker several times, and the
    # module's cluster would then start the next test with its nannies still
    # restarting them (on a loaded machine past any timeout).
    monkeypatch.setenv("DATAGEN_FAULT", "exit:3")
    with connect("local", workers=2) as own:
        own.wait_for_workers(2, timeout=120)
        summary = build_distributed(make_job(tmp_path), SCENES, own, progress=False)
    assert summary.built == SCENES - 1 and set(summary.failures) == {3}
    assert summary.failures[3].error.startswith("KilledWorker")
    assert all(scene_is_complete(tmp_path, index) for index in range(SCENES - 1))


def test_cli_on_an_existing_scheduler_reports_failures_and_exits_1(ready, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("DATAGEN_FAULT", "raise:0")
    out = tmp_path / "cli"
    assert main(cli_args(out, scenes=2) + ["--scheduler", ready.scheduler.address]) == 1
    printed = capsys.readouterr().out
    assert "1 built" in printed and "FAILED scene 0: InjectedFault" in printed
    assert scene_is_complete(out, 1)


@pytest.mark.parametrize("scheduler", ["http://head:8786", "tcp://head", "head:8786"])
def test_malformed_scheduler_is_one_line_error_and_writes_nothing(tmp_path, capsys, scheduler):
    out = tmp_path / "bad"
    assert main(cli_args(out) + ["--scheduler", scheduler]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("datagen: error: --scheduler") and "tcp://HOST:PORT" in error
    assert "\n" not in error and not out.exists()


def test_tls_scheduler_without_dask_tls_settings_is_one_line(tmp_path, capsys):
    out = tmp_path / "tls"
    assert main(cli_args(out) + ["--scheduler", "tls://head:8786"]) == 2
    error = capsys.readouterr().err.strip()
    assert "TLS needs Dask's security settings; set distributed.comm.tls.ca-file" in error
    assert "\n" not in error and not out.exists()


def make_certificates(folder):
    """A CA and one certificate it signed for 127.0.0.1 (every role uses it), by the openssl CLI."""
    import shutil
    import subprocess

    if shutil.which("openssl") is None:
        pytest.skip("needs the openssl command to make test certificates")
    ca, ca_key = folder / "ca.pem", folder / "ca.key"
    cert, key, request = folder / "node.pem", folder / "node.key", folder / "node.csr"
    extensions = folder / "san.cnf"
    extensions.write_text("subjectAltName = IP:127.0.0.1, DNS:localhost\n")
    run = lambda *args: subprocess.run(["openssl", *map(str, args)], check=True, capture_output=True)  # noqa: E731
    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", ca_key, "-out", ca, "-days", "1",
        "-subj", "/CN=datagen-test-ca")
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", key, "-out", request, "-subj", "/CN=127.0.0.1")
    run("x509", "-req", "-in", request, "-CA", ca, "-CAkey", ca_key, "-CAcreateserial", "-out", cert,
        "-days", "1", "-extfile", extensions)
    return ca, cert, key


def test_build_on_a_tls_scheduler_with_dask_security_settings(reference, tmp_path):
    import dask
    from distributed import LocalCluster, Security

    ca, cert, key = make_certificates(tmp_path)
    settings = {"distributed.comm.tls.ca-file": str(ca), "distributed.comm.require-encryption": True}
    for role in ("scheduler", "worker", "client"):
        settings[f"distributed.comm.tls.{role}.cert"] = str(cert)
        settings[f"distributed.comm.tls.{role}.key"] = str(key)
    with dask.config.set(settings):
        with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tls://",
                          security=Security(), dashboard_address=":0") as cluster:
            address = cluster.scheduler_address
            assert address.startswith("tls://")
            with connect(address) as client:
                summary = build_distributed(make_job(tmp_path / "out"), SCENES, client, progress=False)
    assert (summary.built, summary.failures) == (SCENES, {})
    assert digests(tmp_path / "out") == digests(reference)


def test_sigkill_of_the_main_process_stops_the_local_clusters_workers_and_resumes_identically(reference, tmp_path):
    """The OOM killer's case for --scheduler local: Dask's worker processes exit once the
    build's pipe to them closes, so no worker outlives the build, and a rerun completes it."""
    out = tmp_path / "orphans"
    command = [sys.executable, "-m", "datagen", *cli_args(out, scenes=SCENES, workers=2,
                                                          extra=()), "--scheduler", "local"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers = set()
    deadline = time.monotonic() + 240
    while process.poll() is None and (len(workers) < 2 or file_count(out) < 3) and time.monotonic() < deadline:
        workers |= descendants(process.pid)
        time.sleep(0.01)
    assert process.poll() is None, "the build ended before it could be killed"
    process.send_signal(signal.SIGKILL)  # the main process only
    process.wait()
    deadline = time.monotonic() + 30
    while any(alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(alive(pid) for pid in workers), "a Dask worker outlived the build"
    assert main(cli_args(out, scenes=SCENES)) == 0
    assert digests(out) == digests(reference)
