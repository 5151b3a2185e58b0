"""The appearance baseline: binary words, the vocabulary tree, the inverted index."""

from __future__ import annotations

import numpy as np
import pytest

from semloc.baselines.appearance import (
    AppearanceConfig,
    InvertedIndex,
    Vocabulary,
    hamming,
    place_folds,
    select_keyframes,
)


def test_hamming_by_hand():
    a = np.array([[0b00000000, 0b11111111], [0b10101010, 0]], np.uint8)
    b = np.array([[0b00000001, 0b11111111]], np.uint8)
    # row 0 differs in one bit; row 1: 10101010 vs 00000001 (5 bits), 0 vs 11111111 (8)
    np.testing.assert_array_equal(hamming(a, b), [[1], [13]])


def test_inverted_index_l1_score_by_hand():
    # bags over 5 words, L1-normalised: s(a, b) = sum min(a_w, b_w)
    bags = [
        (np.array([0, 2]), np.array([0.5, 0.5], np.float32)),
        (np.array([1, 2, 4]), np.array([0.2, 0.3, 0.5], np.float32)),
        (np.array([3]), np.array([1.0], np.float32)),
    ]
    idx = InvertedIndex(5, bags)
    s = idx.scores(np.array([2, 4]), np.array([0.4, 0.6], np.float32))
    np.testing.assert_allclose(s, [0.4, 0.3 + 0.5, 0.0], atol=1e-6)
    # a bag scores 1 against itself
    for w, v in bags:
        assert idx.scores(w, v).max() == pytest.approx(1.0)


def _clustered_descriptors(rng, centres, n):
    """n descriptors near each centre: a few bits flipped."""
    out = []
    for c in centres:
        bits = np.unpackbits(np.repeat(c[None], n, 0), axis=1)
        flip = rng.random(bits.shape) < 0.03
        out.append(np.packbits(bits ^ flip, axis=1))
    return out


def test_vocabulary_tree_puts_a_cluster_under_one_word():
    rng = np.random.default_rng(0)
    centres = rng.integers(0, 256, (8, 32), dtype=np.uint8)
    images = _clustered_descriptors(rng, centres, 60)
    voc = Vocabulary.train(images, branching=4, depth=3, seed=1)
    assert 8 <= voc.n_words <= 64
    words = [voc.quantize(d) for d in images]
    # each cluster mostly in its own words, the clusters apart
    majority = [np.bincount(w).argmax() for w in words]
    assert len(set(majority)) == 8
    for w, m in zip(words, majority):
        assert (w == m).mean() > 0.5
    # tf-idf bags are L1-normalised
    for d in images:
        _, v = voc.bow(d)
        assert v.sum() == pytest.approx(1.0)


def _textured(rng, size=(160, 200)):
    """A random image of rectangles, discs and noise: plenty of corners for ORB."""
    import cv2

    img = np.full(size, 128, np.uint8)
    for _ in range(40):
        x, y = rng.integers(0, size[1]), rng.integers(0, size[0])
        w, h = rng.integers(5, 40, 2)
        c = int(rng.integers(0, 256))
        if rng.random() < 0.5:
            cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), c, -1)
        else:
            cv2.circle(img, (int(x), int(y)), int(w // 2 + 2), c, -1)
    return img


def test_orb_vocabulary_and_index_retrieve_a_query_image_first():
    pytest.importorskip("cv2")
    from semloc.baselines.appearance import orb_features

    rng = np.random.default_rng(3)
    images = [_textured(rng) for _ in range(8)]
    kfs = [orb_features(im, 300) for im in images]
    assert all(len(k.descriptors) > 30 for k in kfs)
    voc = Vocabulary.train([k.descriptors for k in kfs], branching=6, depth=3, seed=0)
    bags = [voc.bow(k.descriptors) for k in kfs]
    idx = InvertedIndex(voc.n_words, bags)
    for i, k in enumerate(kfs):
        w, v = voc.bow(k.descriptors)
        s = idx.scores(w, v)
        assert int(np.argmax(s)) == i
        assert s[i] == pytest.approx(1.0, abs=1e-5)
    # a shifted, slightly noisy copy of an image still finds its original first
    shifted = np.roll(images[2], (3, 5), axis=(0, 1)).astype(np.int16)
    shifted = np.clip(shifted + rng.integers(-4, 5, shifted.shape), 0, 255).astype(np.uint8)
    w, v = voc.bow(orb_features(shifted, 300).descriptors)
    assert int(np.argmax(idx.scores(w, v))) == 2


def test_keyframes_follow_motion_and_folds_split_places():
    poses = []
    for i in range(10):
        T = np.eye(4)
        T[0, 3] = 0.04 * i  # 4 cm a frame: a keyframe every 3rd
        poses.append(T)
    kf = select_keyframes(poses, AppearanceConfig())
    assert kf == [0, 3, 6, 9]
    assert len(select_keyframes(poses * 1, AppearanceConfig(max_keyframes=2))) == 2
    folds = place_folds(["a", "b", "c", "a", "d"], 2)
    assert set(folds.values()) == {0, 1} and folds["a"] != folds["b"]
