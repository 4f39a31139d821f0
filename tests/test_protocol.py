import numpy as np
import pytest

from deepterra.evaluation.protocol import Protocol, open_set, stratified_group_split
from deepterra.models import create
from deepterra.models.novelty import unknown_score


def _data(n_groups=40, per=25, seed=0):
    rng = np.random.default_rng(seed)
    groups = np.repeat(np.arange(n_groups), per)
    y = np.repeat(rng.integers(0, 3, n_groups), per)
    return y, groups.astype(str)


def test_grouped_split_keeps_groups_on_one_side_and_near_the_fraction():
    y, g = _data()
    for f in (0.3, 0.4, 0.5):
        tr, te = stratified_group_split(y, g, f, seed=3)
        assert not set(g[tr]) & set(g[te])
        assert len(tr) + len(te) == len(y)
        assert abs(len(te) / len(y) - f) < 0.08
        assert set(y[tr]) == {0, 1, 2}


def test_protocol_cycles_fractions_and_is_repeatable():
    y, g = _data()
    p = Protocol(runs=6, split="random", seed=1)
    a, b = p.splits(y, g), p.splits(y, g)
    assert [len(te) for _, te in a] == [round(f * len(y)) for f in (0.3, 0.4, 0.5) * 2]
    assert all((x[1] == z[1]).all() for x, z in zip(a, b))
    grouped = Protocol(runs=3, split="grouped").splits(y, g)
    assert all(not set(g[tr]) & set(g[te]) for tr, te in grouped)


def test_open_set_finds_a_left_out_class_that_lies_between_the_known_ones():
    rng = np.random.default_rng(0)
    y = rng.integers(0, 3, 600)
    centre = np.array([3.0, 0.0, 6.0])[y]  # class 0 sits halfway between 1 and 2
    X = (centre[:, None] + 0.6 * rng.standard_normal((600, 2))).astype(np.float32)
    splits = Protocol(runs=3, split="random").splits(y, None)
    res = open_set(lambda i: create("svm", n_classes=3, random_state=i), X, y, splits, 3)
    assert res["held_out_class"] == [0, 1, 2] and len(res["auroc"]) == 3
    assert res["auroc"][0] > 0.9  # between the known classes: unsure of both
    assert all(0 <= a <= 1 for a in res["auroc"]) and all(k > 0.9 for k in res["known_accuracy"])
    np.testing.assert_allclose(unknown_score(np.array([[0.7, 0.2, 0.1]])), [0.3])


def test_selective_accuracy_and_aurc_by_hand():
    from deepterra.evaluation.protocol import selective_scores

    proba = np.array([[0.3, 0.7], [0.9, 0.1], [0.6, 0.4], [0.2, 0.8]])
    y = np.array([1, 0, 0, 0])  # most confident first: row 1 (0.9) right, row 3 (0.8) wrong, row 0 right, row 2 right
    m, curve = selective_scores(proba, y)
    assert m["selective_0.5"] == 0.5 and m["selective_0.8"] == 2 / 3 and m["selective_1"] == 0.75
    # risk of the top k: 0, 1/2, 1/3, 1/4
    assert m["aurc"] == pytest.approx((0 + 1 / 2 + 1 / 3 + 1 / 4) / 4)
    # the curve at coverage 5 %, 10 %, …: the surest 1, 1, …, 2 (at 50 %), …, 4 samples
    assert len(curve) == 20 and curve[0] == 1.0 and curve[9] == 0.5 and curve[-1] == 0.75
