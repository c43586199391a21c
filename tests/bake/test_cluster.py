"""``lightslab bake --workers N`` / ``--ray ADDRESS`` (bake.cluster): the bytes of a one-process
bake, retried tasks, resume, incremental re-bakes, and a clear message without Ray.

The Ray tests start real clusters: ``--workers 2`` starts (and stops) a local one per command,
and a module fixture starts a head with ``ray start --head --block`` on a free port and its own
temp folder, which the ``--ray`` tests join; it is stopped by signalling that process only.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from conftest import need
from scene_cases import BASE, dump

from lightslab.bake.bundle_read import read_bundle
from lightslab.cli import main

TINY = ["--uv", "4", "--st", "16"]

OBJECTS = [
    {"name": "floor", "primitive": {"type": "box", "extents": [2.0, 0.1, 2.0]}, "translation": [0.0, -0.05, 0.0]},
    {"name": "ball", "primitive": {"type": "sphere", "radius": 0.35}, "translation": [0.0, 0.35, 0.0],
     "albedo": [0.8, 0.3, 0.2]},
    {"name": "twin", "primitive": {"type": "sphere", "radius": 0.35}, "translation": [0.6, 0.35, 0.0],
     "albedo": [0.8, 0.3, 0.2]},
    {"name": "crate", "primitive": {"type": "box", "extents": [0.3, 0.3, 0.3]}, "translation": [-0.6, 0.15, 0.0],
     "albedo": [0.3, 0.6, 0.3]},
]  # fmt: skip
"""Four objects in three bakes (``twin`` shares ``ball``'s)."""


def _scene(path: Path, crate_albedo=(0.3, 0.6, 0.3), crate_size=(0.3, 0.3, 0.3)) -> Path:
    scene = dict(BASE)
    objects = [dict(o) for o in OBJECTS]
    objects[3]["albedo"] = list(crate_albedo)
    objects[3]["primitive"] = {"type": "box", "extents": list(crate_size)}
    scene["objects"] = objects
    path.write_text(dump(scene))
    return path


def _sums(bundle: Path) -> list:
    m = json.loads((bundle / "manifest.json").read_text())
    return [
        (e["name"], e["file"], [(c["slab"], c["name"], c["sha256"]) for c in e["components"]])
        for e in m["objects"]
    ]


def _need_ray():
    try:
        import ray
    except ImportError as exc:
        need("ray", f"pip install 'lightslab[ray]' ({exc})")
    return ray


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory) -> Path:
    return _scene(tmp_path_factory.mktemp("cluster") / "four.toml")


@pytest.fixture(scope="module")
def one_process(scene_file: Path, ctx) -> Path:
    """The reference: a one-process bake."""
    out = scene_file.parent / "one.lsb"
    assert main(["bake", str(scene_file), "-o", str(out), *TINY]) == 0
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ray_head():
    """A Ray head of two CPUs (``ray start --head``), its address; stopped after the module."""
    _need_ray()
    port = _free_port()
    temp = tempfile.mkdtemp(prefix="lsray-")  # short: Ray's socket paths must fit 107 bytes
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    cmd = [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block",
           f"--port={port}", "--node-ip-address=127.0.0.1", "--num-cpus=2", "--num-gpus=0",
           "--include-dashboard=false", f"--temp-dir={temp}", "--object-store-memory=100000000"]  # fmt: skip
    log = Path(temp) / "start.log"
    with open(log, "w") as sink:
        proc = subprocess.Popen(cmd, env=env, stdout=sink, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        while "Ray runtime started" not in log.read_text() and proc.poll() is None:
            if time.monotonic() > deadline:
                break
            time.sleep(0.2)
        if proc.poll() is not None or "Ray runtime started" not in log.read_text():
            pytest.fail("ray start --head did not start:\n" + log.read_text()[-4000:])
        yield f"127.0.0.1:{port}"
    finally:
        os.killpg(proc.pid, signal.SIGTERM)  # this head's process group only
        try:
            proc.wait(timeout=3)
        except subprocess.TimeoutExpired:
            pass
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        shutil.rmtree(temp, ignore_errors=True)


def _records(done: Path) -> list[Path]:
    """The finished done records (not the temporary files a record is written through: a
    worker killed with the driver can leave one, and a bake does not resume from it)."""
    from lightslab.bake.bundle import TMP_PREFIX

    return [p for p in done.glob("*.json") if not p.name.startswith(TMP_PREFIX)]


def _baked(err: str) -> int:
    """Objects baked now, from the total line."""
    line = next(x for x in err.splitlines() if x.startswith("bake total:"))
    return int(line.split(":")[1].split()[0])


def test_workers_2_give_the_bytes_of_one_process(scene_file, one_process, tmp_path, capsys) -> None:
    """A local cluster of two workers: same containers (names and component checksums), in
    scene order; a progress line per object and a total; the cluster is stopped after."""
    ray = _need_ray()
    out = tmp_path / "w2.lsb"
    capsys.readouterr()
    threads = os.environ.get("LP_NUM_THREADS")
    assert main(["bake", str(scene_file), "-o", str(out), *TINY, "--workers", "2"]) == 0
    err = capsys.readouterr().err
    assert os.environ.get("LP_NUM_THREADS") == threads  # the workers' setting stays theirs
    assert _sums(out) == _sums(one_process)
    for name in (o["name"] for o in OBJECTS):
        assert f"bake {name}: " in err and f"/{len(OBJECTS)} done" in err, err
    assert "(same bake as ball)" in err and _baked(err) == 4
    assert not ray.is_initialized()
    assert not (tmp_path / ".w2.lsb.partial").exists()
    read_bundle(out)  # every checksum verifies


def test_slabs_of_their_own_resolution_bake_alike_on_ray_and_resume(ray_head, tmp_path, capsys) -> None:
    """Objects whose slabs have their own st (``slab_st``): a bake on Ray gives the bytes of
    one process, and changing one object's ``slab_st`` re-bakes that object alone."""
    _need_ray()

    def scene(path: Path, crate_st: int) -> Path:
        objects = [dict(o) for o in OBJECTS]
        for o in objects:
            o["bake"] = {"uv": 4, "st": 16}
        objects[1]["bake"]["slab_st"] = {"+y": 24, "-y": 24}
        objects[3]["bake"]["slab_st"] = {"+z": crate_st}
        path.write_text(dump(dict(BASE, objects=objects)))
        return path

    first = scene(tmp_path / "own.toml", 32)
    one, ray_out = tmp_path / "one.lsb", tmp_path / "ray.lsb"
    assert main(["bake", str(first), "-o", str(one)]) == 0
    assert main(["bake", str(first), "-o", str(ray_out), "--ray", ray_head]) == 0
    assert _sums(ray_out) == _sums(one)
    entries = {e["name"]: e for e in json.loads((one / "manifest.json").read_text())["objects"]}
    assert entries["ball"]["slab_st"] == {"+y": 24, "-y": 24} and entries["crate"]["slab_st"] == {"+z": 32}
    capsys.readouterr()
    assert main(["bake", str(scene(tmp_path / "own2.toml", 8)), "-o", str(one), "--ray", ray_head]) == 0
    err = capsys.readouterr().err
    assert _baked(err) == 1 and "bake crate" in err and "bake ball slab" not in err, err
    assert read_bundle(one).objects["crate"].slab_st == {4: 8}


def test_local_workers_share_the_cores_between_their_rasterizers(monkeypatch) -> None:
    """Each local worker's llvmpipe gets cores // workers threads, at least one; a user's
    LP_NUM_THREADS is left alone."""
    from lightslab.bake.cluster_ray import local_environment

    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    assert local_environment(2, cores=2) == {"LP_NUM_THREADS": "1"}
    assert local_environment(3, cores=2) == {"LP_NUM_THREADS": "1"}
    assert local_environment(1, cores=2) == {"LP_NUM_THREADS": "2"}
    assert local_environment(2, cores=16) == {"LP_NUM_THREADS": "8"}
    monkeypatch.setenv("LP_NUM_THREADS", "3")
    assert local_environment(2, cores=2) == {}


def test_ray_address_gives_the_bytes_of_one_process(scene_file, one_process, ray_head, tmp_path) -> None:
    out = tmp_path / "head.lsb"
    assert main(["bake", str(scene_file), "-o", str(out), *TINY, "--ray", ray_head]) == 0
    assert _sums(out) == _sums(one_process)


def test_a_worker_killed_mid_object_is_retried(scene_file, one_process, ray_head, tmp_path, monkeypatch):
    """Each task's first attempt leaves half a container and ends its worker process; Ray runs
    it again, and the bundle is the one-process bundle with no litter."""
    from lightslab.bake.cluster_task import CRASH_ONCE_ENV

    markers = tmp_path / "crashed"
    markers.mkdir()
    monkeypatch.setenv(CRASH_ONCE_ENV, str(markers))
    out = tmp_path / "retried.lsb"
    assert main(["bake", str(scene_file), "-o", str(out), *TINY, "--ray", ray_head]) == 0
    assert sorted(p.name for p in markers.iterdir()) == ["ball", "crate", "floor"]  # one per task
    assert _sums(out) == _sums(one_process)
    assert {p.name for p in (out / "objects").iterdir()} == {Path(e[1]).name for e in _sums(out)}


def test_an_interrupted_bake_keeps_the_bundle_and_resumes(
    scene_file, one_process, ray_head, tmp_path, capsys
):
    """Ctrl-C after the first object: the earlier bundle at OUT is whole and unchanged; the
    next bake keeps what was finished, bakes the rest, and gives the bytes of a clean bake."""
    from lightslab.bake.cluster import BakeOptions, bake_bundle
    from lightslab.bake.cluster_ray import RayPool
    from lightslab.core.scene_load import load_scene

    out = tmp_path / "out.lsb"
    shutil.copytree(one_process, out)
    before = _sums(out)

    def stop(name: str) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt), RayPool(address=ray_head) as pool:
        bake_bundle(load_scene(scene_file), out, options=BakeOptions(uv=5, st=16), pool=pool, on_object=stop)
    assert _sums(out) == before
    read_bundle(out)
    assert _records(tmp_path / ".out.lsb.partial" / "done")  # the finished object's record

    capsys.readouterr()
    assert main(["bake", str(scene_file), "-o", str(out), "--uv", "5", "--st", "16", "--ray", ray_head]) == 0
    err = capsys.readouterr().err
    resumed = err.count("baked by an earlier, unfinished bake, kept")
    assert resumed >= 1 and _baked(err) == len(OBJECTS) - resumed
    clean = tmp_path / "clean.lsb"
    assert main(["bake", str(scene_file), "-o", str(clean), "--uv", "5", "--st", "16"]) == 0
    assert _sums(out) == _sums(clean)
    assert not (tmp_path / ".out.lsb.partial").exists()


def test_an_interrupted_one_process_bake_resumes(scene_file, one_process, tmp_path, capsys) -> None:
    """The same without Ray: the one-process bake stages each object as it is baked, so Ctrl-C
    after the first one leaves OUT as it was and the next bake bakes only the others."""
    from lightslab.bake.cluster import BakeOptions, bake_bundle
    from lightslab.core.scene_load import load_scene

    out = tmp_path / "out.lsb"
    shutil.copytree(one_process, out)
    before = _sums(out)

    def stop(name: str) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        bake_bundle(load_scene(scene_file), out, options=BakeOptions(uv=5, st=16), on_object=stop)
    assert _sums(out) == before
    assert len(_records(tmp_path / ".out.lsb.partial" / "done")) == 1
    capsys.readouterr()
    assert main(["bake", str(scene_file), "-o", str(out), "--uv", "5", "--st", "16"]) == 0
    err = capsys.readouterr().err
    assert err.count("baked by an earlier, unfinished bake, kept") == 1
    assert _baked(err) == len(OBJECTS) - 1
    clean = tmp_path / "clean.lsb"
    assert main(["bake", str(scene_file), "-o", str(clean), "--uv", "5", "--st", "16", "--force"]) == 0
    assert _sums(out) == _sums(clean)
    assert not (tmp_path / ".out.lsb.partial").exists()


def test_a_commit_ended_before_its_manifest_resumes(scene_file, one_process, tmp_path, capsys, monkeypatch):
    """A bake that ends in its commit, after the containers moved into OUT and before the
    manifest write: OUT is the earlier bundle still, and the next bake keeps every object
    (found in OUT's folder) and gives the bytes of a clean bake with no litter."""
    import lightslab.bake.cluster_store as store

    out = tmp_path / "out.lsb"
    shutil.copytree(one_process, out)
    before = _sums(out)
    write = store.write_new_file

    def no_manifest(path, pieces):
        if path.name.startswith(".manifest.json"):
            raise KeyboardInterrupt
        return write(path, pieces)

    monkeypatch.setattr(store, "write_new_file", no_manifest)
    assert main(["bake", str(scene_file), "-o", str(out), "--uv", "5", "--st", "16"]) == 130
    monkeypatch.undo()
    assert _sums(out) == before
    read_bundle(out)
    staged = tmp_path / ".out.lsb.partial"
    assert len(_records(staged / "done")) == len(OBJECTS) and not list((staged / "objects").glob("*.lsf"))

    capsys.readouterr()
    assert main(["bake", str(scene_file), "-o", str(out), "--uv", "5", "--st", "16"]) == 0
    err = capsys.readouterr().err
    assert err.count("baked by an earlier, unfinished bake, kept") == len(OBJECTS) and _baked(err) == 0, err
    clean = tmp_path / "clean.lsb"
    assert main(["bake", str(scene_file), "-o", str(clean), "--uv", "5", "--st", "16"]) == 0
    assert _sums(out) == _sums(clean)
    assert {p.name for p in (out / "objects").iterdir()} == {Path(e[1]).name for e in _sums(out)}
    assert not staged.exists()


def test_a_driver_killed_mid_bake_leaves_the_bundle_and_resumes(one_process, ray_head, tmp_path):
    """SIGKILL of the ``lightslab bake --ray`` process once a first object is finished (no
    cleanup runs): the earlier bundle at OUT is whole and unchanged, and the next bake keeps
    the finished objects and gives the bytes of a clean bake. The crate's focal plane is fine
    enough that its bake (started first: longest first) is still running at the kill."""
    objects = [dict(o, bake={"uv": 5, "st": 16}) for o in OBJECTS]
    objects[3]["bake"] = {"uv": 8, "st": 160}
    scene_file = tmp_path / "heavy.toml"
    scene_file.write_text(dump(dict(BASE, objects=objects)))
    out = tmp_path / "out.lsb"
    shutil.copytree(one_process, out)
    before = _sums(out)
    done = tmp_path / ".out.lsb.partial" / "done"
    cmd = [sys.executable, "-m", "lightslab.cli", "bake", str(scene_file), "-o", str(out), "--ray", ray_head]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while proc.poll() is None and not _records(done) and time.monotonic() < deadline:
        time.sleep(0.05)
    killed = proc.poll() is None
    proc.kill()
    err = proc.communicate()[1]
    assert killed, f"the bake ended before it could be killed:\n{err[-2000:]}"
    assert _sums(out) == before
    read_bundle(out)  # every checksum of the earlier bundle verifies
    assert _records(done)

    rerun = subprocess.run(
        [*cmd[:-2], "--ray", ray_head], capture_output=True, text=True, timeout=300, env=dict(os.environ)
    )
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    resumed = rerun.stderr.count("baked by an earlier, unfinished bake, kept")
    assert resumed >= 1 and _baked(rerun.stderr) == len(OBJECTS) - resumed
    assert "bake crate: baked by an earlier" not in rerun.stderr  # it was killed mid-bake
    clean = tmp_path / "clean.lsb"
    assert main(["bake", str(scene_file), "-o", str(clean)]) == 0
    assert _sums(out) == _sums(clean)
    assert not (tmp_path / ".out.lsb.partial").exists()


def test_a_re_bake_bakes_only_what_changed(scene_file, one_process, ray_head, tmp_path, capsys) -> None:
    """Same scene and settings: nothing is baked, on Ray or here (the keys agree). A new
    uniform colour: no bake either, the entry's tint changes. A changed mesh: that object
    only, the other containers untouched (same files)."""
    out = tmp_path / "inc.lsb"
    shutil.copytree(one_process, out)
    inode = {p.name: p.stat().st_ino for p in (out / "objects").iterdir()}
    capsys.readouterr()
    assert main(["bake", str(scene_file), "-o", str(out), *TINY, "--ray", ray_head]) == 0
    err = capsys.readouterr().err
    assert _baked(err) == 0 and err.count("kept") >= len(OBJECTS)
    assert _sums(out) == _sums(one_process)

    recoloured = _scene(tmp_path / "recoloured.toml", crate_albedo=(0.9, 0.1, 0.1))
    assert main(["bake", str(recoloured), "-o", str(out), *TINY]) == 0
    assert _baked(capsys.readouterr().err) == 0 and _sums(out) == _sums(one_process)
    tint = {e["name"]: e.get("tint") for e in json.loads((out / "manifest.json").read_text())["objects"]}
    assert tint["crate"] == pytest.approx([0.9, 0.1, 0.1])

    changed = _scene(tmp_path / "changed.toml", crate_size=(0.3, 0.6, 0.3))
    assert main(["bake", str(changed), "-o", str(out), *TINY]) == 0
    err = capsys.readouterr().err
    assert "bake crate slab" in err and "bake ball slab" not in err and _baked(err) == 1
    after = {e[0]: e for e in _sums(out)}
    for name, file, sums in _sums(one_process):
        if name != "crate":
            assert after[name] == (name, file, sums)
            assert (out / file).stat().st_ino == inode[Path(file).name]
    assert after["crate"][2] != dict((e[0], e[2]) for e in _sums(one_process))["crate"]

    assert main(["bake", str(changed), "-o", str(out), *TINY, "--force", "--objects", "ball"]) == 0
    assert _baked(capsys.readouterr().err) == 1


def test_without_ray_the_flags_say_how_to_install_it(scene_file, tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    out = tmp_path / "none.lsb"
    for flags in (["--workers", "2"], ["--ray", "127.0.0.1:1"]):
        assert main(["bake", str(scene_file), "-o", str(out), *TINY, *flags]) == 2
        assert "pip install 'lightslab[ray]'" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / ".none.lsb.partial").exists()


def test_workers_and_ray_together_are_refused(scene_file, tmp_path, capsys) -> None:
    assert (
        main(["bake", str(scene_file), "-o", str(tmp_path / "x.lsb"), "--workers", "2", "--ray", "a:1"]) == 2
    )
    assert "--workers and --ray" in capsys.readouterr().err


def test_a_bake_error_on_a_worker_is_the_commands_error(scene_file, ray_head, tmp_path, capsys) -> None:
    """An error of the bake itself (a focal-plane tile beyond the GL limits) is not retried:
    exit status 2 with the baker's message, nothing written."""
    out = tmp_path / "big.lsb"
    rc = main(["bake", str(scene_file), "-o", str(out), "--uv", "2", "--st", "100000", "--ray", ray_head])
    err = capsys.readouterr().err
    assert rc == 2 and "GL_MAX_" in err and "Traceback" not in err, err
    assert not out.exists() and not (tmp_path / ".big.lsb.partial").exists()


def test_ray_at_an_address_nothing_answers_on(scene_file, tmp_path, capsys) -> None:
    _need_ray()
    out = tmp_path / "nobody.lsb"
    assert main(["bake", str(scene_file), "-o", str(out), *TINY, "--ray", f"127.0.0.1:{_free_port()}"]) == 2
    assert "no Ray cluster answers there" in capsys.readouterr().err and not out.exists()
