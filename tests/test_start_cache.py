"""Values kept in the build cache so that a warm run does not compute them again: keyed by all inputs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import controllers.layout as layout
import cosim.assembly as assembly
from cosim.scenario import load


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TENTACLE_COSIM_CACHE", str(tmp_path))
    assembly._cached_periodic_start.cache_clear()
    yield tmp_path
    assembly._cached_periodic_start.cache_clear()


@pytest.fixture
def counted(monkeypatch):
    """Counts the calls of controllers.layout.periodic_start (the computation behind the cache)."""
    calls = []
    real = layout.periodic_start

    def spy(config, bends, *args, **kwargs):
        calls.append((config, tuple(bends)))
        return real(config, bends, *args, **kwargs)

    monkeypatch.setattr(layout, "periodic_start", spy)
    return calls


def _paper_trajectory(counted):
    """The paper scenario's trajectory configuration and bends as ``block_configs`` asks for its periodic start."""
    assembly._cached_periodic_start.cache_clear()
    counted.clear()
    assembly.block_configs(load("paper"))
    ((cfg, bend),) = counted
    return cfg, bend


def _entries(cache):
    return sorted((cache / "layout").glob("periodic-start-*.json"))


def test_periodic_start_is_stored_once_and_read_back_bit_for_bit(cache, counted):
    cfg, bend = _paper_trajectory(counted)
    counted.clear()  # block_configs computed (and stored) it once
    assembly._cached_periodic_start.cache_clear()  # a new process: only the disk entry is left
    q = assembly._cached_periodic_start(cfg, bend)
    assert counted == [] and len(_entries(cache)) == 1
    fresh = layout.periodic_start(cfg, bend)
    assert np.array_equal(q, fresh) and q.shape == (2, 7)


@pytest.mark.parametrize("change", [{"posture_gain": 3.0}, {"a": 0.025}, {"bases": ((0.1, -0.13), (0.3, -0.13))},
                                    {"bend": (1, -1)}])
def test_a_changed_input_is_computed_not_reused(cache, counted, change):
    cfg, bend = _paper_trajectory(counted)
    first = assembly._cached_periodic_start(cfg, bend)
    counted.clear()
    assembly._cached_periodic_start.cache_clear()
    fields = {k: v for k, v in change.items() if k != "bend"}
    other_cfg, other_bend = replace(cfg, **fields), change.get("bend", bend)
    other = assembly._cached_periodic_start(other_cfg, other_bend)
    assert counted == [(other_cfg, other_bend)] and len(_entries(cache)) == 2
    assert not np.allclose(other, first)
    assert np.array_equal(other, layout.periodic_start(other_cfg, other_bend))


def test_the_key_covers_every_configuration_field_and_the_code(cache, counted):
    cfg, bend = _paper_trajectory(counted)
    key = assembly.periodic_start_key(cfg, bend)
    for name, value in cfg.to_dict().items():
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            bumped = value + 1 if isinstance(value, int) else value * (1 + 1e-15) + 1e-300
            try:
                other = replace(cfg, **{name: bumped})
            except ValueError:
                continue  # out of the field's range
            assert assembly.periodic_start_key(other, bend) != key, name
    assert assembly.periodic_start_key(cfg, (1, -1)) != key
    # the modules of the solve: the layout's search, the trajectory's configuration, kinematics and IK
    assert set(assembly._PERIODIC_START_CODE) >= {"controllers.layout", "controllers.trajectory",
                                                  "controllers.trajectory_config", "controllers.kinematics",
                                                  "controllers.ik", "controllers.compiled"}


@pytest.mark.parametrize("damage", ["garbage", "truncated", "wrong shape", "not finite"])
def test_a_corrupt_or_malformed_entry_is_computed_again(cache, counted, damage, capsys):
    from fmu_plant.cache import record_entry

    cfg, bend = _paper_trajectory(counted)
    want = assembly._cached_periodic_start(cfg, bend).copy()
    (entry,) = _entries(cache)
    if damage == "garbage":
        entry.write_bytes(b"\x00\xff not json")
    elif damage == "truncated":
        entry.write_text(entry.read_text()[:40])
    else:  # well-formed and recorded, but not a start posture of this configuration
        entry.write_text("[[1.0, 2.0]]" if damage == "wrong shape" else str([[1e400] * 7] * 2).replace("inf", "1e400"))
        record_entry(entry)
    counted.clear()
    assembly._cached_periodic_start.cache_clear()
    q = assembly._cached_periodic_start(cfg, bend)
    assert counted == [(cfg, bend)] and np.array_equal(q, want)
    if damage in ("garbage", "truncated"):
        assert "is corrupt" in capsys.readouterr().err
    assembly._cached_periodic_start.cache_clear()
    counted.clear()
    assert np.array_equal(assembly._cached_periodic_start(cfg, bend), want) and counted == []  # stored again


def test_an_unwritable_entry_directory_leaves_the_value_uncached(cache, counted):
    (cache / "layout").write_text("a file where the directory of the entries would go")
    cfg, bend = _paper_trajectory(counted)
    assembly._cached_periodic_start.cache_clear()
    counted.clear()
    q = assembly._cached_periodic_start(cfg, bend)
    assert counted == [(cfg, bend)] and np.array_equal(q, layout.periodic_start(cfg, bend))
