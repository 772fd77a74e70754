"""``texbake bake --scheduler``: a real Dask scheduler and workers on 127.0.0.1.

Every output byte and every manifest entry must equal a ``-j 1`` run; a worker
SIGKILLed while it bakes, a scheduler lost mid-run and a client interrupted are
each tried with real processes.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import interruptible_texbake
from texbake.bench import DaskProcesses, scheduler_address
from texbake.formats.image import write_image

distributed = pytest.importorskip("distributed")

#: Voxels per side of the asset a worker is killed in (about a second of one core).
SLOW = 128
#: Seconds a cluster process may take to start (imports numba, texbake's kernels).
START_TIMEOUT = 60

SCENE = """output: {output}
assets:
  sky:      {{type: cube, input: sky.exr, size: 32, mips: true, specular: ggx, min_face: 4,
             sh: {output}/sky_sh.json, irradiance: {output}/sky_irr.ktx2}}
  sky_exr:  {{type: cube, input: sky.exr, size: 16, file: {output}/cubes/sky_copy.exr}}
  sky2:     {{type: cube, input: sky2.exr, size: 24, filter: bilinear}}
  perlin:   {{type: noise3d, noise: perlin, size: 32, fractal: fbm}}
  simplex:  {{type: noise3d, noise: simplex, size: 24}}
  wood:     {{type: noise3d, material: wood, size: 32}}
  marble:   {{type: noise3d, material: marble, size: 32, file: {output}/volumes/marble.ktx2}}
  slow:     {{type: noise3d, noise: simplex, size: {slow}, fractal: fbm, octaves: 8}}
  rock:     {{type: normalmap, input: rock.png, strength: 2.0, displacement: true}}
  rock_ktx: {{type: normalmap, input: rock.png, strength: 4.0, file: {output}/rock_n.ktx2}}
  bumps:    {{type: normalmap, input: bumps.png, format: rgba8}}
  lut:      {{type: brdf_lut, size: 16, samples: 64}}
effects:
  - {{type: envmap, cube: sky, roughness: 0.5}}
  - {{type: ibl, cube: sky, lut: lut, diffuse: sh}}
"""


@pytest.fixture
def inputs(tmp_path):
    import OpenEXR

    rng = np.random.default_rng(7)
    for name, seed in (("sky.exr", 1), ("sky2.exr", 2)):
        pano = (np.random.default_rng(seed).random((32, 64, 3)) * 4.0).astype(np.float32)
        OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                     {"RGB": pano}).write(str(tmp_path / name))
    write_image(tmp_path / "rock.png", (rng.random((48, 48, 1)) * 65535).astype(np.uint16))
    write_image(tmp_path / "bumps.png", (rng.random((32, 32, 1)) * 255).astype(np.uint8))
    return tmp_path


def write_scene(folder, output, slow=24, name=None):
    path = folder / (name or f"{output}.yaml")
    path.write_text(SCENE.format(output=output, slow=slow))
    return path


def bake(scene, *args, **kwargs):
    return subprocess.run([sys.executable, "-m", "texbake.cli", "bake", str(scene), "--all", *args],
                          capture_output=True, text=True, timeout=300, **kwargs)


def outputs(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name not in ("manifest.json", ".texbake.lock")}


def comparable_manifest(folder):
    data = json.loads((folder / "manifest.json").read_text())
    for record in data["assets"].values():
        record.pop("seconds", None)
    return data["assets"]


def no_temporaries(folder):
    return not [p for p in folder.rglob("*") if "~texbake-tmp-" in p.name]


class Cluster(DaskProcesses):
    """The processes a user starts, plus a client to watch the scheduler."""

    def __init__(self, folder: Path, workers: int = 2):
        super().__init__(folder, workers, START_TIMEOUT)
        self.client = distributed.Client(self.address, timeout=START_TIMEOUT, set_as_default=False)
        self.client.wait_for_workers(workers, timeout=START_TIMEOUT)

    def busy_worker_pid(self, timeout: float = 120.0):
        """PID of a worker process while it is executing the slow asset (not just holding it)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            executing = self.client.run(lambda dask_worker: [str(ts.key) for ts in dask_worker.state.executing])
            for worker, keys in executing.items():
                if any(key.startswith("texbake-slow-") for key in keys):
                    return self.client.run(os.getpid, workers=[worker])[worker]
            time.sleep(0.02)
        raise AssertionError("no worker started the slow asset")

    def started(self, prefix: str) -> list:
        """Keys starting with ``prefix`` of every task the scheduler sent to a worker, repeats included."""
        return self.client.run_on_scheduler(
            lambda dask_scheduler: [str(entry[0]) for entry in dask_scheduler.transition_log
                                    if str(entry[0]).startswith(prefix) and entry[2] == "processing"])

    def texbake_tasks(self):
        return self.client.run_on_scheduler(
            lambda dask_scheduler: sorted(str(k) for k in dask_scheduler.tasks if str(k).startswith("texbake-")))

    def close(self):
        try:
            self.client.close(timeout=5)
        except Exception:
            pass
        super().close()


class _Running:
    """A process that runs until told otherwise (``poll`` as ``subprocess.Popen``'s)."""

    def __init__(self):
        self.code = None

    def poll(self):
        return self.code


def test_a_scheduler_file_read_before_its_json_is_whole_is_read_again(tmp_path):
    """dask creates the file and then writes it: read empty in between, it used to fail the
    cluster's start with a JSON error (a CI run met that)."""
    import threading

    path = tmp_path / "scheduler.json"
    path.write_text("")
    writer = threading.Timer(0.3, lambda: path.write_text(json.dumps({"address": "tcp://127.0.0.1:1234"})))
    writer.start()
    try:
        assert scheduler_address(path, _Running(), time.monotonic() + 30) == "tcp://127.0.0.1:1234"
    finally:
        writer.join()
    ended = _Running()
    ended.code = 1
    assert scheduler_address(tmp_path / "none.json", ended, time.monotonic() + 30) is None
    assert scheduler_address(tmp_path / "none.json", _Running(), time.monotonic() + 0.2) is None


@pytest.fixture
def cluster(tmp_path):
    running = Cluster(tmp_path / "cluster")
    yield running
    running.close()


@pytest.fixture
def serial(inputs):
    result = bake(write_scene(inputs, "serial", slow=SLOW), "-j", "1")
    assert result.returncode == 0, result.stderr
    return inputs / "serial"


def test_cluster_bytes_and_manifest_equal_serial_with_a_worker_killed_mid_bake(inputs, serial, cluster):
    scene = write_scene(inputs, "remote", slow=SLOW)
    client = bake_in_background(scene, cluster)
    victim = cluster.busy_worker_pid()
    os.kill(victim, signal.SIGKILL)
    out, err = client.communicate(timeout=300)
    assert client.returncode == 0, err
    # the slow asset was executing on the killed worker, and the scheduler ran it again
    assert len(cluster.started("texbake-slow-")) >= 2
    remote = inputs / "remote"
    assert len(outputs(serial)) >= 16
    assert outputs(remote) == outputs(serial)
    assert comparable_manifest(remote) == comparable_manifest(serial)
    assert no_temporaries(remote)
    # progress lines as results come back, one per asset
    assert err.count("baked") == 12, err


def test_local_cluster_equals_serial_and_verbose_prints_the_dashboard(inputs, serial):
    result = bake(write_scene(inputs, "local"), "--scheduler", "local:2", "-v")
    assert result.returncode == 0, result.stderr
    assert "Dask dashboard: http://" in result.stderr
    local = {k: v for k, v in outputs(inputs / "local").items() if not k.startswith("slow")}
    assert local == {k: v for k, v in outputs(serial).items() if not k.startswith("slow")}


def test_unreachable_scheduler_is_one_line_exit_4_within_the_timeout_and_writes_nothing(inputs):
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    start = time.monotonic()
    result = bake(write_scene(inputs, "nowhere"), "--scheduler", f"tcp://127.0.0.1:{port}", "--connect-timeout", "2")
    assert time.monotonic() - start < 15
    assert result.returncode == 4
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot reach the Dask scheduler within 2 s" in lines[0], result.stderr
    assert not (inputs / "nowhere").exists()


def bake_in_background(scene, cluster):
    """``texbake bake --all --scheduler`` as a real process."""
    return subprocess.Popen(interruptible_texbake("bake", scene, "--all", "--scheduler", cluster.address),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def mid_run(scene, cluster, folder):
    """A cluster bake caught while the slow asset executes and after a first asset finished."""
    client = bake_in_background(scene, cluster)
    cluster.busy_worker_pid()
    deadline = time.monotonic() + 60
    while not (folder / "manifest.json").exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    return client


def test_scheduler_lost_mid_run_stops_with_a_clear_error_and_keeps_what_finished(inputs, cluster):
    scene = write_scene(inputs, "lost", slow=160)
    client = mid_run(scene, cluster, inputs / "lost")
    cluster.client.close()
    cluster.scheduler.kill()
    cluster.scheduler.wait()
    out, err = client.communicate(timeout=120)
    assert client.returncode == 4, err
    assert "lost the Dask scheduler" in err
    folder = inputs / "lost"
    records = json.loads((folder / "manifest.json").read_text())["assets"]
    assert "slow" not in records or records["slow"]["status"] != "baked"
    from texbake.pipeline import file_digest

    for name, record in records.items():
        assert record["status"] == "baked", (name, record, err)
        for file, digest in record["sha256"].items():
            assert file_digest(folder / file) == digest
    assert not (folder / "slow.ktx2").exists()
    assert no_temporaries(folder)
    # the next run bakes only the rest
    again = bake(scene, "-j", "1", "-v")
    assert again.returncode == 0, again.stderr
    assert again.stderr.count(" bakes: ") == 12 - len(records)


def test_a_failing_asset_fails_alone_on_the_cluster(inputs, cluster):
    (inputs / "bumps.png").write_bytes(b"not a png")
    result = bake(write_scene(inputs, "failing"), "--scheduler", cluster.address)
    assert result.returncode == 1
    records = json.loads((inputs / "failing" / "manifest.json").read_text())["assets"]
    assert records["bumps"]["status"] == "failed"
    # the error names the client's file, not the worker's private copy
    assert str(inputs / "bumps.png") in records["bumps"]["error"], records["bumps"]["error"]
    assert "texbake-task-" not in result.stderr
    assert sorted(n for n, r in records.items() if r["status"] == "baked") == sorted(set(records) - {"bumps"})
    # four distinct inputs for seven assets that read files: each sent once
    shipped = cluster.started("texbake-input-")
    assert len(shipped) == len(set(shipped)) == 4


def test_interrupted_client_cancels_its_tasks_and_leaves_nothing_partial(inputs, cluster):
    scene = write_scene(inputs, "interrupted", slow=160)
    client = mid_run(scene, cluster, inputs / "interrupted")
    client.send_signal(signal.SIGINT)
    out, err = client.communicate(timeout=60)
    assert client.returncode == 130, err
    deadline = time.monotonic() + 20
    while cluster.texbake_tasks() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert [k for k in cluster.texbake_tasks() if not k.startswith("texbake-input-")] == []
    folder = inputs / "interrupted"
    assert not (folder / "slow.ktx2").exists()
    assert no_temporaries(folder)
    for record in json.loads((folder / "manifest.json").read_text())["assets"].values():
        assert record["status"] == "baked"


def test_without_distributed_scheduler_says_how_to_install(inputs):
    code = ("import sys; sys.modules['distributed'] = None; from texbake.cli import main; "
            f"sys.argv = ['texbake', 'bake', {str(write_scene(inputs, 'none'))!r}, '--scheduler', 'local']; main()")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 3
    assert "pip install 'texbake[cluster]'" in result.stderr
    assert not (inputs / "none").exists()


def test_scheduler_and_jobs_exclude_each_other(inputs):
    result = bake(write_scene(inputs, "both"), "-j", "2", "--scheduler", "local:2")
    assert result.returncode == 2
    assert "-j and --scheduler exclude each other" in result.stderr


def test_workers_of_another_version_are_refused_by_name():
    from texbake.errors import EXIT_IO
    from texbake.executors.dask import ClusterError, DaskExecutor

    class FakeClient:
        def run(self, function, package, on_error):
            return {"tcp://10.0.0.5:4000": "0.0.1" if package == "texbake" else function(package),
                    "tcp://10.0.0.6:4000": function(package)}

        def scheduler_info(self):
            return {"workers": {}}

        def close(self, timeout):
            pass

    executor = DaskExecutor.__new__(DaskExecutor)
    executor.client, executor.scheduler, executor._cluster = FakeClient(), "tcp://10.0.0.1:8786", None
    with pytest.raises(ClusterError) as caught:
        executor._check_workers()
    assert caught.value.exit_code == EXIT_IO
    assert "tcp://10.0.0.5:4000 runs texbake 0.0.1" in caught.value.message
    assert "10.0.0.6" not in caught.value.message


def test_detached_bake_returns_every_file_under_the_callers_paths(inputs):
    from texbake.bakers.normalmap import NormalMapSpec
    from texbake.pipeline import bake_detached

    source = inputs / "rock.png"
    output = inputs / "out" / "rock_n.ktx2"
    spec = NormalMapSpec(input=str(source)).validate()
    result = bake_detached("normalmap", spec, str(output), None, {str(source): source.read_bytes()},
                           [str(output)], __import__("texbake").__version__)
    assert result["ok"], result
    assert set(result["files"]) == {str(output), str(output) + ".json"}
    assert result["report"]["input"]["file"] == str(source)
    assert not output.exists()  # the caller writes them
    refused = bake_detached("normalmap", spec, str(output), None, {}, [str(output)], "0.0.1")
    assert not refused["ok"] and "runs texbake" in refused["error"]


def test_python_api_bakes_on_a_local_cluster(inputs, serial):
    import texbake

    result = texbake.bake(write_scene(inputs, "api"), all_assets=True, scheduler="local:2")
    assert result.exit_code == 0, result.failed
    baked = {k: v for k, v in outputs(inputs / "api").items() if not k.startswith("slow")}
    assert baked == {k: v for k, v in outputs(serial).items() if not k.startswith("slow")}
    with pytest.raises(texbake.ConfigError, match="exclude each other"):
        texbake.bake(write_scene(inputs, "api"), jobs=2, scheduler="local:2")
