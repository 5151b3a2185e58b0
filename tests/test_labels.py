"""Label sets and their mapping into the 34-word vocabulary."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from semloc.errors import LabelSetError
from semloc.labels import (
    LABEL_SETS,
    N_CLASSES,
    N_WORDS,
    SCANNET20,
    SUNRGBD37,
    WORDS,
    get_label_set,
    labels_to_words,
)

# docs/formats.md's list, written out independently of the module.
DOC_37 = (
    "wall floor cabinet bed chair sofa table door window bookshelf picture counter blinds "
    "desk shelves curtain dresser pillow mirror floor_mat clothes ceiling books "
    "refridgerator television paper towel shower_curtain box whiteboard person night_stand "
    "toilet sink lamp bathtub bag"
).split()


def test_sunrgbd37_is_the_documented_list():
    assert list(SUNRGBD37) == DOC_37
    assert N_CLASSES == 37


def test_words_are_37_minus_structure_in_order():
    expected = [n for n in DOC_37 if n not in ("wall", "floor", "ceiling")]
    assert list(WORDS) == expected
    assert N_WORDS == len(WORDS) == 34
    assert WORDS[0] == "cabinet" and WORDS[-1] == "bag"


def test_sunrgbd37_mapping():
    ids = np.arange(0, 38)
    w = labels_to_words(ids, "sunrgbd37")
    assert w.dtype == np.int16
    assert w[0] == -1  # unknown
    for k in range(1, 38):
        name = DOC_37[k - 1]
        assert w[k] == (WORDS.index(name) if name in WORDS else -1), name
    assert w[1] == -1 and w[2] == -1 and w[22] == -1  # wall, floor, ceiling
    assert w[3] == 0  # cabinet is word 0
    assert (w >= 0).sum() == 34


def test_nyu40_ids_1_to_37_identical_and_38_to_40_no_word():
    nyu = labels_to_words(np.arange(41), "nyu40")
    sun = labels_to_words(np.arange(38), "sunrgbd37")
    np.testing.assert_array_equal(nyu[:38], sun)
    np.testing.assert_array_equal(nyu[38:], [-1, -1, -1])
    assert nyu[0] == -1
    ls = get_label_set("nyu40")
    assert ls.n_classes == 40
    np.testing.assert_array_equal(ls.to_sunrgbd37[1:38], np.arange(1, 38))
    np.testing.assert_array_equal(ls.to_sunrgbd37[[0, 38, 39, 40]], [0, 0, 0, 0])


def test_scannet20_mapping():
    w = labels_to_words(np.arange(21), "scannet20")
    assert SCANNET20[13 - 1] == "desk"
    assert w[13] == WORDS.index("desk") == 11
    assert w[20] == -1  # otherfurniture
    assert w[1] == -1 and w[2] == -1  # wall, floor
    assert w[5] == WORDS.index("chair")
    assert w[15] == WORDS.index("refridgerator")
    assert w[19] == WORDS.index("bathtub")
    ls = get_label_set("scannet20")
    assert ls.n_classes == 20
    assert ls.to_sunrgbd37[13] == DOC_37.index("desk") + 1 == 14
    assert ls.to_sunrgbd37[20] == 0
    for k, name in enumerate(SCANNET20, start=1):
        assert w[k] == (WORDS.index(name) if name in WORDS else -1)


def test_mapping_tables_are_read_only():
    ls = get_label_set("sunrgbd37")
    with pytest.raises(ValueError):
        ls.to_word[3] = 5
    assert ls.to_word[3] == 0


@pytest.mark.parametrize("name,bad", [("sunrgbd37", 38), ("nyu40", 41), ("scannet20", 21)])
def test_id_above_range_raises(name, bad):
    with pytest.raises(LabelSetError) as err:
        labels_to_words(np.array([1, bad, 2]), name)
    assert str(bad) in str(err.value)
    # the highest valid id is accepted
    assert labels_to_words(np.array([bad - 1]), name).shape == (1,)


def test_negative_id_raises():
    with pytest.raises(LabelSetError, match="-1"):
        labels_to_words(np.array([-1, 3]))


def test_float_labels_raise():
    with pytest.raises(LabelSetError, match="integer"):
        labels_to_words(np.array([1.0, 2.0]))


def test_unknown_label_set_lists_known_sets():
    with pytest.raises(LabelSetError) as err:
        get_label_set("coco")
    msg = str(err.value)
    assert "coco" in msg
    for known in LABEL_SETS:
        assert known in msg
    with pytest.raises(LabelSetError, match="sunrgbd37"):
        labels_to_words(np.array([1]), "coco")


def test_empty_labels():
    out = labels_to_words(np.array([], dtype=np.int32))
    assert out.shape == (0,) and out.dtype == np.int16


@given(st.lists(st.integers(0, 40), min_size=1, max_size=60))
def test_nyu40_elementwise(ids):
    w = labels_to_words(np.array(ids, dtype=np.int32), "nyu40")
    for k, v in zip(ids, w):
        name = LABEL_SETS["nyu40"].names[k - 1] if k else None
        assert v == (WORDS.index(name) if name in WORDS else -1)
