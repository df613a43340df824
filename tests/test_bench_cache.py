"""The benchmark's LTM and problem cache: a rerun loads the LTM, a corrupt file is rebuilt."""

from __future__ import annotations

import numpy as np
import pytest

import forward
from polnlos_opt.bench import benchmark_from_dict, expand
from polnlos_opt.bench import cache
from polnlos_opt.bench.sweep import prepare_task
from polnlos_opt.bench.worker import prepare


@pytest.fixture
def builds(monkeypatch):
    """Count the calls of forward.build_ltm (the cache's only way to make an LTM)."""
    calls = []
    real = forward.build_ltm

    def counting(*args, **kw):
        calls.append(args)
        return real(*args, **kw)

    monkeypatch.setattr(forward, "build_ltm", counting)
    return calls


def tiny_group():
    """The problems of tiny x intensity at two black levels (one LTM for both)."""
    b = benchmark_from_dict({
        "name": "cache", "backends": ["clarabel"],
        "grid": {"scenes": ["tiny"], "models": ["intensity"], "images": ["smiley"],
                 "black_levels": [0.0, 0.07], "noise_levels": [0.01], "lams": [1e-4],
                 "constraints": ["exact"], "seeds": [0]}})
    return list(expand(b)[0].values())


def test_ltm_cache_hits_across_black_levels_and_reruns(tmp_path, builds):
    path = tmp_path / "ltm.npz"
    s0 = forward.load_scene("tiny")
    s7 = s0.with_changes(monitor={"black_level": 0.07})
    assert s0.content_hash() != s7.content_hash() and s0.ltm_hash() == s7.ltm_hash()
    built = cache.load_or_build_ltm(s0, "intensity", "exact", path)
    assert len(builds) == 1
    mtime = path.stat().st_mtime_ns
    for scene in (s0, s7):
        got = cache.load_or_build_ltm(scene, "intensity", "exact", path)
        assert got.scene_hash == scene.ltm_hash() == built.scene_hash
        np.testing.assert_array_equal(got.dense(), built.dense())
        np.testing.assert_array_equal(got.offset, built.offset)
    assert len(builds) == 1 and path.stat().st_mtime_ns == mtime
    # another model or frame chain is not this LTM
    assert cache.load_ltm(s0, "linear", "exact", path) is None
    assert cache.load_ltm(s0, "intensity", "thesis", path) is None
    assert cache.load_ltm(s0.with_changes(camera={"patches": [6, 6]}), "intensity", "exact",
                          path) is None


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty", "foreign", "nan", "float32",
                                    "crc"])
def test_corrupt_ltm_cache_is_rebuilt(tmp_path, builds, damage):
    path = tmp_path / "ltm.npz"
    scene = forward.load_scene("tiny")
    built = cache.load_or_build_ltm(scene, "intensity", "exact", path)
    data = path.read_bytes()
    if damage == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        path.write_bytes(b"not an npz" * 100)
    elif damage == "empty":
        path.write_bytes(b"")
    elif damage in ("nan", "float32"):  # the right keys, numbers no problem can use
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
        if damage == "nan":
            arrays["matrix"][0, 0] = np.nan
        else:
            arrays["matrix"] = arrays["matrix"].astype(np.float32)
        np.savez(path, **arrays)
    elif damage == "crc":
        raw = bytearray(data)
        raw[raw.find(b"matrix.npy") + 400] ^= 0x10
        path.write_bytes(bytes(raw))
    else:
        np.savez(path, matrix=np.zeros((2, 2)))  # an npz without the cache's keys
    assert cache.load_ltm(scene, "intensity", "exact", path) is None
    again = cache.load_or_build_ltm(scene, "intensity", "exact", path)
    assert len(builds) == 2
    np.testing.assert_array_equal(again.dense(), built.dense())
    assert cache.load_ltm(scene, "intensity", "exact", path) is not None


def test_second_prepare_loads_the_cached_ltm(tmp_path, builds):
    group = tiny_group()
    assert len({ps.ltm_key for ps in group}) == 1 and len(group) == 2
    task = prepare_task(group, tmp_path)
    events = []
    first = prepare(task, events.append)
    assert not first["errors"] and set(first["problems"]) == {ps.key for ps in group}
    n_builds = len(builds)
    ltm_file = tmp_path / "cache" / "ltm" / f"{group[0].ltm_key}.npz"
    mtime = ltm_file.stat().st_mtime_ns
    second = prepare(task, events.append)
    assert second == first and len(builds) == n_builds
    assert ltm_file.stat().st_mtime_ns == mtime
    assert events == [{"event": "started"}] * 2


def test_unreadable_problem_cache_counts_as_missing(tmp_path):
    p = tmp_path / "p.npz"
    assert cache.cached_problem_info(p) is None
    p.write_bytes(b"torn")
    assert cache.cached_problem_info(p) is None


def test_problem_cache_with_a_corrupt_member_counts_as_missing(tmp_path):
    """A CRC error in any member (not only those problem_info reads) means rebuild."""
    group = tiny_group()
    task = prepare_task(group[:1], tmp_path)
    assert not prepare(task, lambda e: None)["errors"]
    path = tmp_path / "cache" / "problems" / f"{group[0].key}.npz"
    assert cache.cached_problem_info(path) is not None
    raw = bytearray(path.read_bytes())
    raw[raw.find(b"gram.npy") + 300] ^= 0x01
    path.write_bytes(bytes(raw))
    assert cache.cached_problem_info(path) is None
