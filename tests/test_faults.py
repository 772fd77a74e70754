"""Real faults and hostile inputs: a full disk, escaping names, alias bombs, concurrent and
killed runs, dead workers, damaged manifests, and the one-line errors that replace crashes.

ENOSPC comes from a tiny tmpfs when the tests run as root (CI does), kills are real
SIGKILLs of real processes, and concurrency is two real ``texbake bake`` processes.
"""

import contextlib
import errno
import fcntl
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from texbake.errors import EXIT_CONFIG, EXIT_FAILED, EXIT_IO
from texbake.formats import atomic
from texbake.formats.image import write_image

from helpers import interruptible_texbake, texbake_with_peak_memory

IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


def texbake(*args, cwd=None, timeout=300, **kwargs):
    return subprocess.run([sys.executable, "-m", "texbake.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout, **kwargs)


def one_error_line(result):
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("texbake: error: "), result.stderr
    return lines[0]


@contextlib.contextmanager
def mounted_tmpfs(folder: Path, options: str):
    folder.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)], capture_output=True)
    if done.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)


@pytest.fixture
def height_png(tmp_path):
    rng = np.random.default_rng(7)
    height = (rng.random((256, 256)) * 65535).astype(np.uint16)
    path = tmp_path / "height.png"
    write_image(path, height[..., None])
    return path


def write_scene(folder: Path, text: str, name="scene.yaml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


def manifest_of(folder: Path) -> dict:
    return json.loads((folder / "manifest.json").read_text())


def sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


# -- 1. a full disk -------------------------------------------------------------------------

@pytest.mark.skipif(not IS_ROOT, reason="mounting a tmpfs needs root; the injected-ENOSPC test below runs anyway")
@pytest.mark.parametrize("extension", [".png", ".tif", ".ktx2", ".exr"])
def test_full_disk_fails_cleanly_and_keeps_the_old_output(tmp_path, height_png, extension):
    with mounted_tmpfs(tmp_path / "disk", "size=16k") as disk:
        target = disk / f"n{extension}"
        target.write_bytes(b"old output")
        extra = ["--format", "rgba16f"] if extension == ".exr" else []
        result = texbake("normalmap", height_png, "-o", target, *extra)
        assert result.returncode == EXIT_IO, result.stderr
        assert str(target) in one_error_line(result)
        assert target.read_bytes() == b"old output"
        assert sorted(p.name for p in disk.iterdir()) == [target.name]  # no temporary left behind


@pytest.mark.skipif(not IS_ROOT, reason="mounting a tmpfs needs root")
def test_full_disk_in_a_scene_records_nothing_as_up_to_date(tmp_path, height_png):
    with mounted_tmpfs(tmp_path / "disk", "size=40k") as disk:
        scene = write_scene(tmp_path, f"""output: {disk}
allow_outside_output: true
assets:
  rock: {{type: normalmap, input: {height_png}, file: {disk}/rock.png}}
effects:
  - {{type: bump, normal: rock}}
""")
        first = texbake("bake", scene)
        assert first.returncode != 0
        assert not (disk / "rock.png").exists()
        second = texbake("bake", scene)
        assert second.returncode != 0 and "up-to-date" not in second.stderr


def test_truncated_or_emptied_output_is_baked_again(tmp_path, height_png):
    scene = write_scene(tmp_path, f"""output: out
assets:
  rock: {{type: normalmap, input: {height_png}, file: out/rock.png}}
effects:
  - {{type: bump, normal: rock}}
""")
    assert texbake("bake", scene).returncode == 0
    target = tmp_path / "out" / "rock.png"
    good = target.read_bytes()
    for damaged in (good[: len(good) // 2], b""):
        target.write_bytes(damaged)
        result = texbake("bake", scene)
        assert result.returncode == 0 and "baked" in result.stderr, result.stderr
        assert target.read_bytes() == good


def test_a_write_that_reports_success_but_does_not_read_back_is_refused(tmp_path, monkeypatch):
    """OpenImageIO's PNG writer returns True on a full disk: the read-back catches it."""
    import OpenImageIO

    from texbake.formats import image

    target = tmp_path / "n.png"
    target.write_bytes(b"old output")
    real_open = image._open_input

    def truncating_open(path):
        if atomic.TMP_MARKER in Path(path).name:
            data = Path(path).read_bytes()
            Path(path).write_bytes(data[: len(data) // 2])
        return real_open(path)

    monkeypatch.setattr(image, "_open_input", truncating_open)
    with pytest.raises(image.OutputError, match="does not read back"):
        image.write_image(target, np.full((64, 64, 3), 7, np.uint8))
    assert target.read_bytes() == b"old output"
    assert [p.name for p in tmp_path.iterdir()] == ["n.png"]
    assert OpenImageIO.geterror() == ""


def test_png_and_tiff_keep_unassociated_alpha_exactly(tmp_path):
    from texbake.formats.image import read_image

    rng = np.random.default_rng(3)
    data = rng.integers(0, 256, (8, 8, 4), dtype=np.uint8)
    data[0, 0] = (100, 50, 200, 128)
    for name in ("a.png", "a.tif"):
        write_image(tmp_path / name, data)
        back, _ = read_image(tmp_path / name, role="data")
        assert np.array_equal(np.rint(back * 255).astype(np.uint8), data)


# -- 2. names and paths that leave the output folder --------------------------------------

@pytest.mark.parametrize("name", ["../../pwned", "/tmp/pwned-abs", "a/../../x", "sub/x", ".hidden",
                                  ".hidden.~texbake-tmp-4000000", "a\\0b", "x" * 101, "-dash", "a b"])
def test_asset_names_must_be_plain(tmp_path, name):
    scene = write_scene(tmp_path, f'output: out\nassets:\n  "{name}": {{type: noise3d, size: 4}}\neffects: []\n')
    result = texbake("bake", scene, "--all")
    assert result.returncode == EXIT_CONFIG, result.stderr
    assert f"{scene}:3: assets: " in one_error_line(result)
    assert "asset names are 1 to 100 of" in result.stderr
    assert not (tmp_path / "out").exists() and not Path("/tmp/pwned-abs.ktx2").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.yaml"]


@pytest.mark.parametrize("key,value", [("file", "out/evil.ktx2"), ("file", "/tmp/evil-abs.ktx2"),
                                       ("file", "out/inner/../evil.ktx2"), ("displacement", "out/evil_disp.exr")])
def test_output_files_stay_inside_output_unless_allowed(tmp_path, height_png, key, value):
    asset = f"{{type: normalmap, input: {height_png}, {key}: {value}}}"
    text = f"output: out/inner\nassets:\n  rock: {asset}\neffects:\n  - {{type: displacement, map: rock}}\n"
    scene = write_scene(tmp_path, text)
    result = texbake("bake", scene)
    assert result.returncode == EXIT_CONFIG
    assert f"{scene}:3: assets.rock.{key}: " in one_error_line(result)
    assert "outside the output folder" in result.stderr and "allow_outside_output: true" in result.stderr
    assert not (tmp_path / "out").exists()
    if value.startswith("out/evil"):  # paths are relative to the scene file
        allowed = write_scene(tmp_path, "allow_outside_output: true\n" + text, "allowed.yaml")
        assert texbake("bake", allowed).returncode == 0
        assert (tmp_path / value).is_file()


def test_symlink_inside_output_cannot_lead_outside(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "out" / "link").symlink_to(tmp_path / "elsewhere")
    scene = write_scene(tmp_path, "output: out\nassets:\n  v: {type: noise3d, size: 4, file: out/link/v.ktx2}\n"
                                  "effects: []\n")
    result = texbake("bake", scene, "--all")
    assert result.returncode == EXIT_CONFIG and "outside the output folder" in result.stderr
    assert not list((tmp_path / "elsewhere").iterdir())


# -- 3. alias bombs ---------------------------------------------------------------------------

def billion_laughs(levels: int) -> str:
    lines = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    lines += [f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, levels)]
    return "\n".join(lines) + f"\noutput: out\nassets: {{}}\neffects: []\npreview: {{size: *a{levels - 1}}}\n"


@pytest.mark.parametrize("levels", [6, 7, 9])
def test_alias_bomb_is_refused_quickly_and_small(tmp_path, levels):
    scene = write_scene(tmp_path, billion_laughs(levels))
    result, peak = texbake_with_peak_memory("bake", scene, timeout=60)  # a hang fails, not a slow pass
    assert result.returncode == EXIT_CONFIG
    assert "expands to more than 100000 YAML values through aliases" in one_error_line(result)
    assert peak < 200_000  # KiB


def test_aliases_that_stay_small_still_work(tmp_path):
    scene = write_scene(tmp_path, "output: out\nassets:\n  a: &small {type: noise3d, size: 4}\n  b: *small\n"
                        "effects:\n  - {type: solid, volume: a}\n  - {type: solid, volume: b}\n")
    assert texbake("bake", scene).returncode == 0
    assert (tmp_path / "out" / "a.ktx2").read_bytes() == (tmp_path / "out" / "b.ktx2").read_bytes()


MERGES = """output: out
x-templates:
  volume: &volume {type: noise3d, period: 2}
assets:
  a: &noise {<<: *volume, size: 8}
  b: {<<: *noise, size: 16}
  c: {<<: [{seed: 7, size: 4}, *noise], material: wood}
  d: {size: 4, <<: *noise}
effects: []
"""


def test_merge_keys_give_a_mapping_the_keys_it_does_not_set(tmp_path):
    """YAML's ``<<: *defaults``: keys set beside it win wherever they stand, and of a list of
    mappings the first that sets a key; as PyYAML's own loader reads them."""
    import yaml

    from texbake.scene import _load_yaml

    scene = write_scene(tmp_path, MERGES)
    assert _load_yaml(scene).value == yaml.safe_load(MERGES)
    assert _load_yaml(scene).value["assets"]["c"] == {"type": "noise3d", "size": 4, "period": 2, "seed": 7,
                                                     "material": "wood"}
    assert texbake("bake", scene, "--all").returncode == 0
    out = tmp_path / "out"
    assert (out / "b.ktx2").stat().st_size > (out / "a.ktx2").stat().st_size > (out / "d.ktx2").stat().st_size
    # d is a at size 4: the same bytes as a scene that says so
    plain = write_scene(tmp_path, "output: plain\nassets:\n  d: {type: noise3d, size: 4, period: 2}\n"
                                  "effects: []\n", "plain.yaml")
    assert texbake("bake", plain, "--all").returncode == 0
    assert (tmp_path / "plain" / "d.ktx2").read_bytes() == (out / "d.ktx2").read_bytes()


def test_top_level_keys_from_x_on_are_left_alone_and_others_refused(tmp_path):
    """A place for anchors that is no asset (docker-compose's convention); a misspelt key is
    still an error, and says where such keys may go."""
    kept = write_scene(tmp_path, "output: out\nx-notes: {owner: lighting}\nassets: {}\neffects: []\n", "x.yaml")
    assert texbake("bake", kept).returncode == 0
    typo = write_scene(tmp_path, "output: out\ndefaults: {size: 4}\nassets: {}\neffects: []\n", "t.yaml")
    result = texbake("bake", typo)
    assert result.returncode == EXIT_CONFIG
    assert f"{typo}:2: defaults: unknown key (expected" in one_error_line(result)
    assert "or a key from x- on" in one_error_line(result)


def test_a_merge_of_something_else_than_mappings_is_a_config_error(tmp_path):
    scene = write_scene(tmp_path, "output: out\nassets:\n  a: &n {type: noise3d, size: 4}\n"
                                  "  b: {<<: [*n, 3]}\neffects: []\n")
    result = texbake("bake", scene)
    assert result.returncode == EXIT_CONFIG
    assert f"{scene}:4: <<: merges a mapping (or a list of mappings)" in one_error_line(result)


def test_a_merge_key_bomb_is_refused_quickly_and_small(tmp_path):
    lines = ["output: out", "assets: {}", "effects: []", "a0: &a0 {k: [1, 2, 3, 4, 5, 6, 7, 8, 9]}"]
    lines += [f"a{i}: &a{i} {{<<: *a{i - 1}, " + ", ".join(f"k{j}: *a{i - 1}" for j in range(9)) + "}"
              for i in range(1, 9)]
    scene = write_scene(tmp_path, "\n".join(lines) + "\n")
    result, peak = texbake_with_peak_memory("bake", scene, timeout=60)
    assert result.returncode == EXIT_CONFIG
    assert "expands to more than 100000 YAML values through aliases" in one_error_line(result)
    assert peak < 200_000  # KiB


def test_recursive_alias_and_complex_keys_are_config_errors(tmp_path):
    recursive = write_scene(tmp_path, "output: out\nassets: &x {a: *x}\neffects: []\n", "r.yaml")
    result = texbake("bake", recursive)
    assert result.returncode == EXIT_CONFIG and f"{recursive}:2: recursive YAML alias" in one_error_line(result)
    complex_key = write_scene(tmp_path, "output: out\nassets: {}\neffects: []\n? [a, b]\n: 1\n", "k.yaml")
    result = texbake("bake", complex_key)
    assert result.returncode == EXIT_CONFIG
    assert f"{complex_key}:4: mapping keys must be plain names" in one_error_line(result)


# -- 4. two assets, one file ------------------------------------------------------------------

def test_two_assets_writing_one_file_is_refused(tmp_path):
    scene = write_scene(tmp_path, """output: out
assets:
  first: {type: noise3d, size: 4, file: out/Shared.ktx2}
  second: {type: noise3d, size: 4, seed: 2, file: out/shared.ktx2}
effects: []
""")
    result = texbake("bake", scene, "--all")
    assert result.returncode == EXIT_CONFIG
    line = one_error_line(result)
    assert f"{scene}:4: assets.second: output" in line and "also written by asset 'first'" in line
    clash = write_scene(tmp_path, "output: out\nassets:\n  manifest: {type: noise3d, size: 4, file: out/manifest.json}\n"
                                  "effects: []\n", "m.yaml")
    result = texbake("bake", clash, "--all")
    assert result.returncode == EXIT_CONFIG and "texbake's own manifest.json" in result.stderr


# -- 5. concurrent bakes into one folder ----------------------------------------------------------

CONCURRENT = """output: out
assets:
  vol: {{type: noise3d, size: 48, seed: {seed}}}
effects:
  - {{type: solid, volume: vol}}
"""


def test_concurrent_bakes_leave_a_manifest_that_matches_the_files(tmp_path):
    scenes = [write_scene(tmp_path, CONCURRENT.format(seed=seed), f"s{seed}.yaml") for seed in (1, 2)]
    for _ in range(3):
        runs = [subprocess.Popen([sys.executable, "-m", "texbake.cli", "bake", str(s)], stderr=subprocess.PIPE,
                                 text=True) for s in scenes]
        for run in runs:
            run.communicate(timeout=300)
        assert [run.returncode for run in runs] == [0, 0]
        record = manifest_of(tmp_path / "out")["assets"]["vol"]
        assert record["sha256"]["vol.ktx2"] == sha256(tmp_path / "out" / "vol.ktx2")
    # whichever ran last, the other scene must now see a different file and bake again
    last_key = manifest_of(tmp_path / "out")["assets"]["vol"]["action_key"]
    other = next(s for s in scenes if texbake("bake", s, "--dry-run", "--json").stdout.count(last_key) == 0)
    result = texbake("bake", other)
    assert result.returncode == 0 and "baked" in result.stderr


def test_a_second_bake_waits_for_the_lock_or_fails_with_no_wait(tmp_path):
    scene = write_scene(tmp_path, CONCURRENT.format(seed=1))
    (tmp_path / "out").mkdir()
    with open(tmp_path / "out" / ".texbake.lock", "a+b") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        refused = texbake("bake", scene, "--no-wait")
        assert refused.returncode == EXIT_IO
        assert "another texbake bake is writing into this folder" in one_error_line(refused)
        waiting = subprocess.Popen([sys.executable, "-m", "texbake.cli", "bake", str(scene)], stderr=subprocess.PIPE,
                                   text=True)
        first_line = waiting.stderr.readline()
        assert "waiting for another bake" in first_line
        assert waiting.poll() is None and not (tmp_path / "out" / "vol.ktx2").exists()
    waiting.communicate(timeout=300)
    assert waiting.returncode == 0
    assert (tmp_path / "out" / "vol.ktx2").is_file()


# -- 6, 7. killed parents, dead workers --------------------------------------------------------------

# each of a and b takes a worker several seconds (about 10 s on the 2-core machine): at 256^3 and
# six octaves, once simplex had become faster, the bake ended before the tests could interrupt it
SLOW = """output: out
assets:
  a: {type: noise3d, size: 384, noise: simplex, octaves: 8, format: r32f}
  b: {type: noise3d, size: 384, noise: simplex, octaves: 8, format: r32f, seed: 1}
  c: {type: noise3d, size: 8, seed: 2}
effects:
  - {type: solid, volume: a}
  - {type: solid, volume: b}
  - {type: solid, volume: c}
"""


def children_of(pid: int) -> list:
    found = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        with contextlib.suppress(OSError):
            found += [int(c) for c in (task / "children").read_text().split()]
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def start_workers(scene: Path, jobs: int):
    process = subprocess.Popen(interruptible_texbake("bake", scene, "-j", jobs), stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    workers = []
    while time.time() < deadline:
        workers = [c for c in children_of(process.pid) if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()]
        if len(workers) == jobs:
            break
        time.sleep(0.05)
    assert len(workers) == jobs, "the workers did not start"
    time.sleep(2.0)  # the workers have imported texbake and hold a task
    assert process.poll() is None, "the bake finished before it could be interrupted"
    return process, workers


def wait_gone(pids, seconds=20.0):
    deadline = time.time() + seconds
    while time.time() < deadline and any(alive(p) for p in pids):
        time.sleep(0.05)
    return [p for p in pids if alive(p)]


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT])
def test_workers_die_with_the_parent(tmp_path, how):
    scene = write_scene(tmp_path, SLOW)
    process, workers = start_workers(scene, 2)
    process.send_signal(how)
    _, stderr = process.communicate(timeout=60)
    assert wait_gone(workers) == [], "orphaned workers survived the parent"
    if how != signal.SIGKILL:
        assert process.returncode == 130 and "interrupted" in stderr
    # whatever finished is kept; the next run bakes the rest and leaves no temporary (two workers:
    # the two slow volumes at once)
    assert texbake("bake", scene, "-j", 2).returncode == 0
    assert not [p for p in (tmp_path / "out").iterdir() if atomic.TMP_MARKER in p.name]


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_dead_worker_fails_only_its_asset(tmp_path):
    scene = write_scene(tmp_path, SLOW)
    process, workers = start_workers(scene, 2)
    os.kill(workers[0], signal.SIGKILL)
    _, stderr = process.communicate(timeout=300)
    assert process.returncode == EXIT_FAILED, stderr
    records = manifest_of(tmp_path / "out")["assets"]
    failed = [n for n, r in records.items() if r["status"] == "failed"]
    assert len(failed) == 1, stderr
    assert records[failed[0]]["error"] == "worker process died from SIGKILL (killed: out of memory, or by a user)"
    for name in set(records) - set(failed):
        assert records[name]["status"] == "baked"
        assert records[name]["sha256"][f"{name}.ktx2"] == sha256(tmp_path / "out" / f"{name}.ktx2")
    again = texbake("bake", scene)
    assert again.returncode == 0 and again.stderr.count("baked") == 1


# -- 8. stray temporaries ----------------------------------------------------------------------

def dead_pid() -> int:
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


def test_temporaries_of_dead_processes_are_removed_by_the_next_run(tmp_path):
    scene = write_scene(tmp_path, CONCURRENT.format(seed=1))
    assert texbake("bake", scene).returncode == 0
    out = tmp_path / "out"
    stale = out / f".vol{atomic.TMP_MARKER}{dead_pid()}-0.ktx2"
    stale.write_bytes(b"half a file")
    live = out / f".vol{atomic.TMP_MARKER}{os.getpid()}-0.ktx2"  # a live writer's file stays
    live.write_bytes(b"being written")
    unrelated = out / ".hidden.texbake-tmp-4000000"
    unrelated.write_bytes(b"not ours")
    result = texbake("bake", scene)
    assert result.returncode == 0 and "up-to-date" in result.stderr
    assert not stale.exists() and live.exists() and unrelated.exists()


def test_temporary_names_fit_the_file_system_for_long_legal_names(tmp_path):
    name = "n" * 245 + ".ktx2"  # 250 bytes: legal, but "." + marker + pid would pass 255
    assert texbake("noise3d", "-o", tmp_path / name, "--size", "4").returncode == 0
    assert (tmp_path / name).is_file()
    too_long = texbake("noise3d", "-o", tmp_path / ("n" * 300 + ".ktx2"), "--size", "4")
    assert too_long.returncode == EXIT_CONFIG
    assert "output file name is 305 bytes, longer than the 255 a file system allows" in one_error_line(too_long)


# -- 9. normal map and displacement: all or nothing ----------------------------------------------

@pytest.mark.skipif(not IS_ROOT, reason="mounting a tmpfs needs root")
def test_normal_and_displacement_are_replaced_together_on_a_full_disk(tmp_path, height_png):
    with mounted_tmpfs(tmp_path / "disk", "size=160k") as disk:
        normal, disp = disk / "n.png", disk / "d.exr"
        normal.write_bytes(b"old normal")
        disp.write_bytes(b"old displacement")
        # about 150 KiB of normal map PNG fits, the float displacement does not
        result = texbake("normalmap", height_png, "-o", normal, "--displacement", disp, "--disp-format", "r32f")
        assert result.returncode == EXIT_IO, result.stderr
        assert normal.read_bytes() == b"old normal" and disp.read_bytes() == b"old displacement"
        assert sorted(p.name for p in disk.iterdir()) == ["d.exr", "n.png"]


def test_normal_and_displacement_are_replaced_together_when_a_write_fails(tmp_path, height_png, monkeypatch):
    from texbake.pipeline import run_asset
    from texbake.bakers import normalmap

    normal, disp = tmp_path / "n.png", tmp_path / "d.exr"
    normal.write_bytes(b"old normal")
    disp.write_bytes(b"old displacement")
    real = atomic.atomic_path

    @contextlib.contextmanager
    def failing(target, verify=None):
        with real(target, verify) as tmp:
            yield tmp
            if Path(target).suffix == ".exr":
                raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("texbake.formats.exr.atomic_path", failing)
    spec = normalmap.NormalMapSpec(input=str(height_png)).validate()
    with pytest.raises(atomic.OutputError, match="No space left on device"):
        run_asset("normalmap", spec, normal, displacement_output=disp)
    assert normal.read_bytes() == b"old normal" and disp.read_bytes() == b"old displacement"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.exr", "height.png", "n.png"]


# -- 10. damaged manifests -----------------------------------------------------------------------

@pytest.mark.parametrize("content", ["[]", "null", '{"assets": []}', '{"assets": {"vol": 3}}', "{not json", ""])
def test_a_damaged_manifest_is_treated_as_absent(tmp_path, content):
    scene = write_scene(tmp_path, CONCURRENT.format(seed=1))
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "manifest.json").write_text(content)
    for extra in ([], ["--force"]):
        (tmp_path / "out" / "manifest.json").write_text(content)
        result = texbake("bake", scene, *extra)
        assert result.returncode == 0, result.stderr
        assert "baked" in result.stderr
        if content != '{"assets": {"vol": 3}}':
            assert "manifest" in result.stderr and "treating it as absent, every asset re-bakes" in result.stderr
        assert manifest_of(tmp_path / "out")["assets"]["vol"]["status"] == "baked"


# -- 11-14. clear errors instead of internal errors ------------------------------------------------

def test_one_line_errors_for_hostile_values(tmp_path):
    cases = [
        (["noise3d", "-o", tmp_path / "v.ktx2", "--max-memory", "inf"], EXIT_CONFIG, "max_memory: expected bytes"),
        (["noise3d", "-o", tmp_path / "v.ktx2", "--max-memory", "1e400"], EXIT_CONFIG, "max_memory: expected bytes"),
        (["noise3d", "-o", tmp_path / "v.ktx2", "--gain", "1e308", "--octaves", "16"], EXIT_CONFIG,
         "past float32's range"),
        (["noise3d", "-o", tmp_path / "v.ktx2", "--gain", "1e3", "--octaves", "16", "--format", "r32f"], EXIT_CONFIG,
         "gain: 1000.0 over 16 octaves"),
        (["preview", "--lattice", "-1x5:2x-3", "-o", tmp_path / "p"], EXIT_CONFIG,
         "--lattice.repeat: expected an integer from 1 to 1000, got -1"),
    ]
    for argv, code, message in cases:
        result = texbake(*argv)
        assert result.returncode == code, (argv, result.stderr)
        assert message in one_error_line(result), (argv, result.stderr)
    assert not list(tmp_path.iterdir())


def test_nothing_reaches_a_float_output_past_its_range(tmp_path):
    """The largest accepted gain still writes only finite values."""
    from texbake.formats.ktx2 import read_ktx2

    out = tmp_path / "v.ktx2"
    assert texbake("noise3d", "-o", out, "--size", "8", "--gain", "300", "--octaves", "16", "--format",
                   "r32f").returncode == 0
    assert np.isfinite(read_ktx2(out).levels[0]).all()


def test_output_folders_that_are_files(tmp_path):
    (tmp_path / "afile").write_text("x")
    for output in ("afile", "afile/below"):
        scene = write_scene(tmp_path, f"output: {output}\nassets:\n  v: {{type: noise3d, size: 4}}\neffects: []\n")
        result = texbake("bake", scene, "--all")
        assert result.returncode == EXIT_IO
        assert "afile: is a file, expected an output directory" in one_error_line(result)
    result = texbake("preview", "--lattice", "2x2:0.5x0.5", "-o", tmp_path / "afile")
    assert result.returncode == EXIT_IO and "is a file, expected an output directory" in one_error_line(result)


@pytest.mark.skipif(not IS_ROOT, reason="mounting a read-only tmpfs needs root (root ignores mode bits)")
def test_preview_into_a_read_only_folder(tmp_path):
    with mounted_tmpfs(tmp_path / "ro", "ro,size=64k") as folder:
        result = texbake("preview", "--lattice", "2x2:0.5x0.5", "-o", folder)
        assert result.returncode == EXIT_IO and "not writable" in one_error_line(result)


def test_max_memory_is_checked_from_the_header_before_decoding(tmp_path):
    import OpenEXR

    path = tmp_path / "big.exr"
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"Y": np.zeros((8192, 16384), np.float16)}).write(str(path))
    assert path.stat().st_size < 1_000_000
    result, peak = texbake_with_peak_memory("cube", path, "-o", tmp_path / "c.ktx2", "--max-memory", "64M")
    assert result.returncode == EXIT_CONFIG
    assert "max_memory: decoding" in one_error_line(result) and "16384x8192x1" in result.stderr
    assert peak < 300_000  # KiB: nothing near the 512 MiB of decoded pixels


def test_exr_metadata_that_is_not_a_number(tmp_path, height_png):
    import OpenEXR

    normal, disp = tmp_path / "n.ktx2", tmp_path / "d.exr"
    assert texbake("normalmap", height_png, "-o", normal, "--displacement", disp).returncode == 0
    with OpenEXR.File(str(disp)) as source:
        header, channels = dict(source.header()), {k: v.pixels for k, v in source.channels().items()}
    header["texbake:scale"] = "abc"
    OpenEXR.File(header, channels).write(str(disp))
    result = texbake("preview", "--normal", normal, "--displacement", disp, "-o", tmp_path / "p")
    assert result.returncode == EXIT_IO
    assert f"{disp}: displacement map metadata texbake:scale = 'abc' is not a finite number" in one_error_line(result)


def test_damaged_files_give_one_line_and_exit_4_in_every_container(tmp_path, height_png):
    good = {".png": tmp_path / "n.png", ".exr": tmp_path / "n.exr", ".ktx2": tmp_path / "n.ktx2"}
    for extension, path in good.items():
        extra = ["--format", "rgba16f"] if extension == ".exr" else []
        assert texbake("normalmap", height_png, "-o", path, *extra).returncode == 0
        cut = tmp_path / f"cut{extension}"
        data = path.read_bytes()
        cut.write_bytes(data[: len(data) * 2 // 3])
        result = texbake("inspect", cut)
        assert result.returncode == EXIT_IO, (extension, result.stderr)
        assert str(cut) in one_error_line(result)
    cut = tmp_path / "cut.png"
    result = texbake("normalmap", cut, "-o", tmp_path / "again.png")
    assert result.returncode == EXIT_IO and "libpng" not in result.stderr
    one_error_line(result)


def test_tiff_outputs_are_byte_reproducible_and_keep_their_metadata(tmp_path, height_png):
    from texbake.formats import read_texture

    first, second = tmp_path / "a.tif", tmp_path / "b.tif"
    assert texbake("normalmap", height_png, "-o", first, "--convention", "directx").returncode == 0
    time.sleep(1.1)  # a DateTime tag would now differ
    assert texbake("normalmap", height_png, "-o", second, "--convention", "directx").returncode == 0
    assert first.read_bytes() == second.read_bytes()
    texture = read_texture(first)
    assert texture.semantic == "normal" and texture.metadata["convention"] == "directx"
