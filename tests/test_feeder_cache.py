"""The converted-feeder cache (hybrid.cases.feeder_cache): a case read again takes its feeders
from the cache; an edited feeder file, a corrupt or foreign entry are rebuilt, never used; the
cache switched off writes nothing. Feeders are compared field by field, exactly (the cache
must give the very arrays the conversion gives: tolerance 0)."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pandapower as pp
import pytest

from hybrid.bench.command import write_case
from hybrid.cases import feeder_cache, load_case
from hybrid.cases import loader as case_loader
from networks import synthetic


def _assert_same_feeders(got, expected):
    assert len(got) == len(expected)
    for a, b in zip(got, expected, strict=True):
        for field in dataclasses.fields(a):
            x, y = getattr(a, field.name), getattr(b, field.name)
            if field.name == "net":
                for table in ("bus", "line", "load", "ext_grid"):
                    assert x[table].equals(y[table]), table
            elif isinstance(x, np.ndarray):
                np.testing.assert_array_equal(x, y)
            else:
                assert x == y, field.name


@pytest.fixture
def case_file(tmp_path, monkeypatch):
    """A case on a 30-bus synthetic net in its own folder, the cache in another."""
    monkeypatch.setenv(feeder_cache.CACHE_ENV, str(tmp_path / "cache"))
    folder = tmp_path / "case"
    folder.mkdir()
    pp.to_json(synthetic(30, seed=0), str(folder / "net.json"))
    return write_case(folder, 30, 0.9)


def _uncached(case, monkeypatch):
    with monkeypatch.context() as patch:
        patch.setenv(feeder_cache.CACHE_ENV, "off")
        return load_case(case).feeders()


def _entries(tmp_path):
    return sorted((tmp_path / "cache").glob("*.pickle"))


def test_a_case_read_again_takes_its_feeders_from_the_cache(case_file, tmp_path, monkeypatch):
    first = load_case(case_file).feeders()
    assert len(_entries(tmp_path)) == 1
    monkeypatch.setattr(case_loader, "_read_feeders", _fail)  # no conversion the second time
    _assert_same_feeders(load_case(case_file).feeders(), first)
    monkeypatch.undo()
    _assert_same_feeders(first, _uncached(case_file, monkeypatch))


def _fail(*args, **kwargs):
    raise AssertionError("the feeders were converted again")


def test_an_edited_feeder_file_is_read_again(case_file, tmp_path, monkeypatch):
    before = load_case(case_file).feeders()
    net = pp.from_json(str(case_file.parent / "net.json"))
    net.line["length_km"] *= 1.5
    pp.to_json(net, str(case_file.parent / "net.json"))
    after = load_case(case_file).feeders()
    assert not np.array_equal(after[0].r_pu, before[0].r_pu)
    _assert_same_feeders(after, _uncached(case_file, monkeypatch))
    assert len(_entries(tmp_path)) == 2  # the stale entry is never asked for again


@pytest.mark.parametrize("damage", ["garbage", "truncated", "foreign key", "no feeders"])
def test_a_damaged_entry_is_rebuilt_never_used(case_file, tmp_path, monkeypatch, damage):
    expected = load_case(case_file).feeders()
    (entry,) = _entries(tmp_path)
    data = entry.read_bytes()
    entry.write_bytes({
        "garbage": b"not a pickle at all",
        "truncated": data[: len(data) // 2],
        "foreign key": pickle.dumps({"key": "another", "feeders": expected}),
        "no feeders": pickle.dumps({"key": entry.stem, "feeders": ["x"]}),
    }[damage])
    _assert_same_feeders(load_case(case_file).feeders(), expected)
    assert feeder_cache._read(entry, entry.stem) is not None  # written again, whole


def test_the_cache_off_writes_nothing(case_file, tmp_path, monkeypatch):
    monkeypatch.setenv(feeder_cache.CACHE_ENV, "off")
    load_case(case_file).feeders()
    assert not (tmp_path / "cache").exists()
    assert feeder_cache.feeder_key("simbench:1-LV-rural1--0-sw", "t", "auto") is None


def test_a_folder_that_cannot_be_written_only_means_no_cache(case_file, tmp_path,
                                                             monkeypatch):
    (tmp_path / "blocked").write_text("a file where the folder would be")
    monkeypatch.setenv(feeder_cache.CACHE_ENV, str(tmp_path / "blocked" / "cache"))
    _assert_same_feeders(load_case(case_file).feeders(), _uncached(case_file, monkeypatch))
