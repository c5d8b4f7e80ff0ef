"""Preference data from label stores: canonical labels, skipped corrupt rows, stores merged, split."""

import sqlite3

import numpy as np
import pytest

from sensei.data.chunks import load_chunk
from sensei.errors import SenseiError
from sensei.motif.data import SkippedLabelWarning, apply_split, load_preferences, load_split, make_split, save_split
from test_motif_helpers import oracle_pairs, write_label_store, write_synthetic_replay


@pytest.fixture
def run(tmp_path):
    refs = write_synthetic_replay(tmp_path, chunks=2, steps=12, size=16)
    return tmp_path, refs


def test_labels_are_read_as_canonical_whatever_the_presentation_order(run):
    run_dir, refs = run
    pairs = [(refs[0][0], refs[1][0], 0, 1), (refs[2][0], refs[3][0], 1, 1), (refs[4][0], refs[5][0], 2, 0)]
    db = write_label_store(run_dir / "annotations" / "a" / "labels.sqlite", run_dir, pairs)
    data = load_preferences([db])
    assert data.labels.tolist() == [0, 1, 2]
    chunk = load_chunk(run_dir / refs[0][0].split("#")[0])
    np.testing.assert_array_equal(data.frames[data.index_a[0]], chunk["frames/main"][0])
    np.testing.assert_array_equal(data.frames[data.index_b[0]], chunk["frames/main"][1])
    assert data.vectors is not None and data.vectors.shape == (len(data.frames), 1)


def test_unknowns_and_pending_rows_are_dropped_and_frames_deduplicated(run):
    run_dir, refs = run
    pairs = [(refs[0][0], refs[1][0], 0, 0), (refs[0][0], refs[2][0], 3, 0), (refs[1][0], refs[2][0], 1, 0)]
    db = write_label_store(run_dir / "l.sqlite", run_dir, pairs)
    conn = sqlite3.connect(db)
    conn.execute("INSERT INTO pairs (ref_a, ref_b, swapped, status) VALUES (?, ?, 0, 'pending')",
                 (refs[5][0], refs[6][0]))
    conn.commit()
    conn.close()
    data = load_preferences([db])
    assert data.labels.tolist() == [0, 1]
    assert len(data.frames) == 3  # refs 0, 1, 2 once each
    assert data.sources[0]["unknown_dropped"] == 1 and data.sources[0]["skipped"] == 0


def test_corrupt_or_half_written_rows_are_skipped_with_a_warning_naming_them(tmp_path):
    refs = write_synthetic_replay(tmp_path, chunks=2, steps=12, size=16, frame_every=2)
    good = (refs[0][0], refs[1][0], 0, 0)
    torn = tmp_path / "replay" / "stream0" / "000001.npz"
    torn.write_bytes(torn.read_bytes()[:100])  # a half-written chunk
    pairs = [
        good,
        (refs[0][0], refs[2][0], None, 0),  # id 2: status done but no label yet
        (refs[0][0], refs[3][0], "zero", 0),  # id 3: garbage label
        (refs[0][0], refs[4][0], 7, 0),  # id 4: label out of range
        ("not-a-ref", refs[1][0], 0, 0),  # id 5
        (refs[0][0], "replay/stream0/000000.npz#999", 1, 0),  # id 6: index out of range
        (refs[0][0], "replay/stream0/000000.npz#1", 1, 0),  # id 7: frame of step 1 not kept
        (refs[0][0], "replay/missing/000000.npz#0", 1, 0),  # id 8: chunk missing
        (refs[1][0], refs[-1][0], 1, 0),  # id 9: chunk torn
    ]
    db = write_label_store(tmp_path / "l.sqlite", tmp_path, pairs)
    with pytest.warns(SkippedLabelWarning) as caught:
        data = load_preferences([db])
    messages = [str(w.message) for w in caught]
    for pair_id in range(2, 10):
        assert any(f"pair {pair_id}:" in m for m in messages), (pair_id, messages)
    assert len(data) == 1 and data.labels.tolist() == [0]
    assert len(data.skipped) == 8


def test_several_stores_are_merged_with_distinct_keys(run, tmp_path):
    run_dir, refs = run
    first = write_label_store(run_dir / "a.sqlite", run_dir, oracle_pairs(refs, 6, seed=1))
    second = write_label_store(run_dir / "b.sqlite", run_dir, oracle_pairs(refs, 4, seed=2))
    data = load_preferences([first, second])
    assert len(data) == 10 and len(set(data.keys)) == 10
    assert [s["used"] for s in data.sources] == [6, 4]


def test_a_store_from_a_moved_run_folder_is_found_next_to_its_replay(run, tmp_path):
    run_dir, refs = run
    db = write_label_store(run_dir / "annotations" / "job" / "labels.sqlite", run_dir,
                           oracle_pairs(refs, 3), meta={"run_dir": "/nonexistent/run"})
    assert len(load_preferences([db])) == 3


def test_no_usable_pairs_is_an_error_that_says_what_to_do(run):
    run_dir, refs = run
    db = write_label_store(run_dir / "l.sqlite", run_dir, [(refs[0][0], refs[1][0], 3, 0)])
    with pytest.raises(SenseiError, match="annotate"):
        load_preferences([db])


def test_split_is_saved_and_new_pairs_are_left_out(run, tmp_path):
    run_dir, refs = run
    db = write_label_store(run_dir / "l.sqlite", run_dir, oracle_pairs(refs, 20))
    data = load_preferences([db])
    split = make_split(data.keys, 0.25, seed=3)
    save_split(tmp_path, split)
    assert load_split(tmp_path) == split
    train, val, unused = apply_split(data, split)
    assert (len(train), len(val), unused) == (15, 5, 0)
    assert not set(train.keys) & set(val.keys)
    grown = load_preferences([db, write_label_store(run_dir / "m.sqlite", run_dir, oracle_pairs(refs, 4, seed=9))])
    assert apply_split(grown, split)[2] == 4
