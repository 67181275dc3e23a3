"""Degradation models on hand-made cuboids, checked against hand-computed states."""

from __future__ import annotations

import numpy as np
import pytest

from mapqual.core.base.errors import StudyError
from mapqual.core.degradation.degrade import (
    MODELS,
    NEIGHBOUR_OFFSETS,
    degradation_states,
    iterations_for,
    model_rng,
    parse_models,
    voxel_permutation,
)


def hand_cuboid():
    """2×2×2 cuboid, flat order i·4 + j·2 + k: voxels 0 and 5 occupied, voxel 3 at 0.25."""
    gt = np.zeros((2, 2, 2), np.float32)
    gt[0, 0, 0] = 1.0  # flat 0
    gt[1, 0, 1] = 1.0  # flat 5
    gt[0, 1, 1] = 0.25  # flat 3
    return gt


PERM = np.array([5, 3, 6, 0, 1, 2, 4, 7])


@pytest.mark.parametrize(
    "model, expected",
    [
        # edit flat voxels 5, 3, 6 in that order; states n = 0..3
        (
            "occ",
            [
                [1, 0, 0, 0.25, 0, 1, 0, 0],
                [1, 0, 0, 0.25, 0, 1, 0, 0],
                [1, 0, 0, 1, 0, 1, 0, 0],
                [1, 0, 0, 1, 0, 1, 1, 0],
            ],
        ),
        (
            "free",
            [
                [1, 0, 0, 0.25, 0, 1, 0, 0],
                [1, 0, 0, 0.25, 0, 0, 0, 0],
                [1, 0, 0, 0, 0, 0, 0, 0],
                [1, 0, 0, 0, 0, 0, 0, 0],
            ],
        ),
        (
            "unknown",
            [
                [1, 0, 0, 0.25, 0, 1, 0, 0],
                [1, 0, 0, 0.25, 0, 0.5, 0, 0],
                [1, 0, 0, 0.5, 0, 0.5, 0, 0],
                [1, 0, 0, 0.5, 0, 0.5, 0.5, 0],
            ],
        ),
        (
            "flip",
            [
                [1, 0, 0, 0.25, 0, 1, 0, 0],
                [1, 0, 0, 0.25, 0, 0, 0, 0],
                [1, 0, 0, 0.75, 0, 0, 0, 0],
                [1, 0, 0, 0.75, 0, 0, 1, 0],
            ],
        ),
    ],
)
def test_deterministic_models_by_hand(model, expected):
    states = degradation_states(hand_cuboid(), model, PERM, 3)
    assert states.shape == (4, 2, 2, 2) and states.dtype == np.float32
    np.testing.assert_array_equal(states.reshape(4, 8), np.array(expected, np.float32))


def test_undegraded_state_is_the_reference():
    gt = hand_cuboid()
    for m in MODELS:
        st = degradation_states(gt, m, PERM, 8, np.random.default_rng(0))
        np.testing.assert_array_equal(st[0], gt)
        assert st.shape[0] == 9


def test_random_model_edits_one_voxel_per_state_with_uniform_values():
    gt = np.zeros((10, 10, 10), np.float32)
    perm = np.random.default_rng(1).permutation(1000)
    st = degradation_states(gt, "random", perm, 1000, np.random.default_rng(2)).reshape(1001, -1)
    for n in (1, 17, 500, 1000):
        changed = np.flatnonzero(st[n] != st[n - 1])
        assert set(changed) <= {perm[n - 1]}
    final = st[-1]
    assert np.all((final >= 0) & (final < 1))
    # 1000 U(0,1) draws: mean 0.5 ± 4σ (σ = 1/sqrt(12000))
    assert abs(final.mean() - 0.5) < 4 / np.sqrt(12000)
    # untouched voxels keep their value after a partial run
    part = degradation_states(gt, "random", perm, 10, np.random.default_rng(2)).reshape(11, -1)
    untouched = np.setdiff1d(np.arange(1000), perm[:10])
    assert np.all(part[-1, untouched] == 0)


class FixedChoices:
    """A stand-in generator whose `integers` returns chosen neighbour-offset indices."""

    def __init__(self, choices):
        self.choices = np.asarray(choices)

    def integers(self, low, high, size):
        assert (low, high) == (0, 26) and size == len(self.choices)
        return self.choices


def offset_index(d):
    return int(np.flatnonzero((NEIGHBOUR_OFFSETS == np.array(d)).all(axis=1))[0])


def test_shift_by_hand_including_clamping():
    n = 3
    gt = (np.arange(27, dtype=np.float32) / 26.0).reshape(n, n, n)  # every voxel distinct
    perm = np.array([0, 13, 0 + 0 + 2, 26] + [1, 3])  # last two unused
    choices = [
        offset_index((-1, -1, -1)),  # corner (0,0,0) outwards on all axes: clamps to itself → no-op
        offset_index((1, 1, 1)),  # centre (1,1,1) ↔ (2,2,2) = flat 26
        offset_index((-1, 1, 0)),  # (0,0,2) + (-1,1,0) clamps to (0,1,2) = flat 5
        offset_index((1, 0, -1)),  # (2,2,2) + (1,0,-1) clamps to (2,2,1) = flat 25
    ]
    st = degradation_states(gt, "shift", perm[:4], 4, FixedChoices(choices)).reshape(5, 27)
    v = gt.reshape(-1).copy()
    np.testing.assert_array_equal(st[0], v)
    np.testing.assert_array_equal(st[1], v)  # no-op
    v[[13, 26]] = v[[26, 13]]
    np.testing.assert_array_equal(st[2], v)
    v[[2, 5]] = v[[5, 2]]
    np.testing.assert_array_equal(st[3], v)
    # (2,2,2) now holds the centre's old value; it moves on to flat 25
    v[[26, 25]] = v[[25, 26]]
    np.testing.assert_array_equal(st[4], v)
    assert st[4][25] == np.float32(13 / 26)


def test_shift_swaps_with_a_26_neighbour():
    n = 5
    gt = (np.arange(n**3, dtype=np.float32) / n**3).reshape(n, n, n)
    perm = np.random.default_rng(3).permutation(n**3)
    st = degradation_states(gt, "shift", perm, 60, np.random.default_rng(4)).reshape(61, -1)
    for it in range(1, 61):
        diff = np.flatnonzero(st[it] != st[it - 1])
        assert len(diff) in (0, 2)
        if len(diff) == 2:
            assert perm[it - 1] in diff
            a, b = (np.array(np.unravel_index(d, (n, n, n))) for d in diff)
            assert np.abs(a - b).max() == 1
        assert sorted(st[it]) == sorted(st[0])  # values are only moved


def test_one_permutation_shared_by_all_models():
    gt = np.zeros((4, 4, 4), np.float32)
    perm = voxel_permutation(64, study_seed=11, sample=2)
    np.testing.assert_array_equal(perm, voxel_permutation(64, 11, 2))
    assert not np.array_equal(perm, voxel_permutation(64, 11, 3))
    assert sorted(perm) == list(range(64))
    for m in ("occ", "unknown", "flip", "random"):
        st = degradation_states(gt, m, perm, 20, model_rng(11, 2, m)).reshape(21, -1)
        for it in range(1, 21):
            assert set(np.flatnonzero(st[it] != st[it - 1])) <= {perm[it - 1]}
    # model draws are keyed by the model name, not by its position in --models
    a = model_rng(11, 2, "random").random(3)
    np.testing.assert_array_equal(a, model_rng(11, 2, "random").random(3))
    assert not np.allclose(a, model_rng(11, 2, "shift").random(3))


def test_iterations_and_models_options():
    assert iterations_for(1000, iterations=200) == 200
    assert iterations_for(1000, max_fraction=0.2) == 200
    assert iterations_for(1000, max_fraction=1.0) == 1000
    assert iterations_for(8, max_fraction=0.01) == 1
    for bad in ({"iterations": 0}, {"iterations": 1001}, {"max_fraction": 0.0}, {"max_fraction": 1.5}, {}):
        with pytest.raises(StudyError):
            iterations_for(1000, **bad)
    with pytest.raises(StudyError):
        iterations_for(1000, iterations=10, max_fraction=0.1)
    assert parse_models("occ, flip") == ("occ", "flip")
    with pytest.raises(StudyError, match="unknown model"):
        parse_models("occ,blur")
    with pytest.raises(StudyError, match="twice"):
        parse_models("occ,occ")


def test_bad_cuboids_and_permutations():
    with pytest.raises(StudyError, match="shape"):
        degradation_states(np.zeros((2, 3, 2)), "occ", PERM, 1)
    with pytest.raises(StudyError, match="probabilities"):
        degradation_states(np.full((2, 2, 2), np.nan), "occ", PERM, 1)
    with pytest.raises(StudyError, match="repeated"):
        degradation_states(hand_cuboid(), "occ", np.array([1, 1, 2]), 2)
    with pytest.raises(StudyError, match="random generator"):
        degradation_states(hand_cuboid(), "shift", PERM, 2)
    with pytest.raises(StudyError, match="unknown degradation model"):
        degradation_states(hand_cuboid(), "melt", PERM, 2)


# ------------------------------------------------------------- sampling and world types
from mapqual.core.degradation.study import ReferenceCuboids, sample_cuboids, split_quotas, world_type_of  # noqa: E402


def test_split_quotas_even_with_water_filling():
    assert split_quotas({"a": 100, "b": 100, "c": 100}, 10) == {"a": 4, "b": 3, "c": 3}
    assert split_quotas({"a": 2, "b": 100, "c": 100}, 30) == {"a": 2, "b": 14, "c": 14}
    assert split_quotas({"a": 2, "b": 3}, 30) == {"a": 2, "b": 3}  # fewer available than asked
    assert sum(split_quotas({"a": 7, "b": 1, "c": 50}, 40).values()) == 40
    with pytest.raises(StudyError):
        split_quotas({"a": 1}, 0)


def _refs(counts, n=2):
    out = []
    for k, (world, c) in enumerate(counts):
        cub = np.zeros((c, n, n, n), np.float32)
        cub[:, 0, 0, 0] = 1
        cub[:, 1, 1, 1] = np.arange(c) / max(c, 1)  # distinct per cuboid
        out.append(
            ReferenceCuboids(f"ref{k}.npz", world, cub, np.arange(c * 3, dtype=float).reshape(c, 3), 0.1)
        )
    return out


def test_stratified_sampling_is_deterministic_and_balanced():
    refs = _refs([("trees", 50), ("rect", 30), ("trees", 20), ("cross", 4)])
    s = sample_cuboids(refs, 30, seed=5)
    assert len(s) == 30
    counts = {w: int((s.world == w).sum()) for w in set(s.world.tolist())}
    assert counts == {"cross": 4, "rect": 13, "trees": 13}
    assert s.available == {"trees": 70, "rect": 30, "cross": 4}
    again = sample_cuboids(list(reversed(refs[:3])) + [refs[3]], 30, seed=5)
    # the order the references are given in does not matter
    np.testing.assert_array_equal(again.cuboids, s.cuboids)
    np.testing.assert_array_equal(again.source, s.source)
    other = sample_cuboids(refs, 30, seed=6)
    assert not np.array_equal(other.cuboids, s.cuboids)
    # no cuboid drawn twice within a world
    for w in ("rect", "trees"):
        src = [f"{a}:{tuple(c)}" for a, c in zip(s.source[s.world == w], s.corners[s.world == w])]
        assert len(set(src)) == len(src)
    with pytest.raises(StudyError, match="no U_occ"):
        sample_cuboids(_refs([("a", 0)]), 3, 0)
    mixed = _refs([("a", 3)]) + [
        ReferenceCuboids("x", "b", np.zeros((1, 3, 3, 3), np.float32), np.zeros((1, 3)), 0.1)
    ]
    with pytest.raises(StudyError, match="differ in resolution or cuboid size"):
        sample_cuboids(mixed, 3, 0)


def test_world_type_sources(tmp_path):
    assert world_type_of(tmp_path / "x.npz", {"world_type": "forest"}) == "forest"
    assert world_type_of(tmp_path / "x.npz", {"world": {"parameters": {"asset": "cross"}}}) == "cross"
    folder = tmp_path / "w1"
    folder.mkdir()
    (folder / "world.json").write_text('{"parameters": {"asset": "helicoid"}}')
    assert world_type_of(tmp_path / "ref.npz", {"source": str(folder / "world.ply")}) == "helicoid"
    assert world_type_of(folder / "ref.npz") == "helicoid"
    assert world_type_of(tmp_path / "trees_poisson-cluster_50.npz") == "trees"
    assert world_type_of(tmp_path / "tree03.npz") == "trees"
    assert world_type_of(tmp_path / "parking_lot_2.npz") == "parking_lot"


# ------------------------------------------------------------------- evaluating states
from mapqual.core.degradation.degrade import (  # noqa: E402
    degradation_task,
    evaluate_states,
    make_degradation_tasks,
    split_metrics,
)


def sparse_cuboid(n=5):
    gt = np.zeros((n, n, n), np.float32)
    gt[1, 1, 0:3] = 1
    gt[3, 2, 2] = 1
    gt[2, 4, 4] = 1
    return gt


@pytest.mark.parametrize("model", ["occ", "free", "shift", "flip"])
def test_wd_of_every_state_matches_pot(model):
    ot = pytest.importorskip("ot")
    gt = sparse_cuboid()
    n = gt.shape[0]
    perm = voxel_permutation(n**3, 3, 0)
    states = degradation_states(gt, model, perm, 25, model_rng(3, 0, model))
    cols = evaluate_states(gt, states, {"res": 0.1, "metrics": ("wd_occ",)})
    assert list(cols) == ["wd_occ"]
    idx = np.indices((n, n, n)).reshape(3, -1).T.astype(float)
    M = ((idx[:, None, :] - idx[None, :, :]) ** 2).sum(-1)

    def hist(v):
        h = np.maximum(2.0 * v.reshape(-1).astype(np.float64) - 1.0, 0.0) + 1e-6
        return h / h.sum()

    b = hist(gt)
    for s in (0, 1, 7, 13, 25):
        ref = ot.sinkhorn2(hist(states[s]), b, M, reg=1.0)
        assert cols["wd_occ"][s] == pytest.approx(float(ref), rel=1e-6), s


def test_deduplicated_states_equal_a_full_batch():
    from mapqual.core.quality.metrics import compute_metrics

    gt = sparse_cuboid()
    perm = voxel_permutation(125, 4, 1)
    for model in ("free", "shift", "unknown"):
        states = degradation_states(gt, model, perm, 30, model_rng(4, 1, model))
        names = ("cov", "acc", "ahd", "kap", "dkl")
        got = evaluate_states(
            gt, states, {"res": 0.1, "occ_thresholds": (0.7, 0.8), "reg_dists": (0.05, 0.1), "metrics": names}
        )
        ref = compute_metrics(
            np.broadcast_to(gt, states.shape), states, 0.1, (0.7, 0.8), (0.05, 0.1), names, observed=True
        )
        assert set(got) == set(ref)
        for k in ref:
            np.testing.assert_allclose(got[k], ref[k], rtol=1e-6, err_msg=k)


def test_degradation_task_table():
    gt = np.stack([sparse_cuboid(), sparse_cuboid()[::-1]])
    opts = {"res": 0.1, "metrics": ("dkl", "wd_occ", "cov", "acc", "ahd", "kap")}
    tasks = make_degradation_tasks(gt, ("occ", "random"), iterations=10, seed=2, metric_options=opts)
    assert [t.task_id for t in tasks] == ["s00000-occ", "s00000-random", "s00001-occ", "s00001-random"]
    tab = degradation_task(tasks[2])
    assert tab["n"].tolist() == list(range(11))
    assert set(tab["sample"].tolist()) == {1} and set(tab["model"].tolist()) == {"occ"}
    # undegraded state: perfect scores, zero distances (DKL of a cuboid with itself is 0)
    assert tab["cov@0.8@0.05"][0] == 1 and tab["acc@0.8@0.05"][0] == 1 and tab["kap@0.8"][0] == 1
    assert tab["ahd@0.8"][0] == 0 and tab["dkl"][0] == pytest.approx(0.0, abs=1e-6)
    assert tab["n_gt"][0] == 5
    # the task is a pure function of its spec
    again = degradation_task(tasks[2])
    for k in tab:
        np.testing.assert_array_equal(tab[k], again[k])


def test_metric_selection():
    assert split_metrics("dkl,wd_occ,cov") == (("dkl", "cov"), ("occ",))
    assert split_metrics(("wd",)) == ((), ("occ", "free"))
    with pytest.raises(StudyError, match="U_empty"):
        split_metrics("l1")
    with pytest.raises(StudyError, match="unknown metric"):
        split_metrics("cov,bogus")


def test_reference_grid_and_cuboids_file_give_the_same_cuboids(tmp_path):
    from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
    from mapqual.core.quality.cuboids import extract_reference_cuboids
    from mapqual.formats.products.cuboid_file import save_cuboids
    from mapqual.formats.products.grid_npz import save_grid_npz
    from mapqual.formats.products.study_inputs import load_reference_cuboids

    v = np.zeros((8, 8, 4), np.float32)
    v[1, 2, 3] = v[6, 6, 0] = v[5, 1, 1] = 1  # three occupied voxels in three 4×4×4 cuboids
    grid = VoxelGrid(v, 0.1, np.full(3, KEY_OFFSET), kind="binary", metadata={"world_type": "forest"})
    save_grid_npz(grid, tmp_path / "g.npz")
    a = load_reference_cuboids(tmp_path / "g.npz", cuboid=0.4)
    assert a.world == "forest" and len(a.cuboids) == 3
    np.testing.assert_allclose(
        sorted(map(tuple, a.corners)), [(0.0, 0.0, 0.0), (0.4, 0.0, 0.0), (0.4, 0.4, 0.0)]
    )
    save_cuboids(extract_reference_cuboids(grid, 0.4, occupied_only=False), tmp_path / "c_trees.npz")
    b = load_reference_cuboids(tmp_path / "c_trees.npz")
    assert b.world == "trees"  # no world metadata in the cuboids file: from the file name
    np.testing.assert_array_equal(a.cuboids, b.cuboids)  # U_empty cuboids of the file are left out
    np.testing.assert_array_equal(a.corners, b.corners)
    with pytest.raises(StudyError, match="a logodds grid"):
        save_grid_npz(VoxelGrid(v, 0.1, np.full(3, KEY_OFFSET), kind="logodds"), tmp_path / "m.npz")
        load_reference_cuboids(tmp_path / "m.npz", cuboid=0.4)


def test_stagnating_states_are_given_up_early_and_solved_as_pot():
    """Sparse cuboids on which Sinkhorn stalls above 1e-9: the accelerated chain abandons
    them long before 1000 iterations, and the study reports POT's own value for them."""
    import warnings

    ot = pytest.importorskip("ot")
    from mapqual.core.quality.sinkhorn import (
        SinkhornState,
        cost_matrix,
        sinkhorn_cuboids,
        transport_histograms,
    )

    rng = np.random.default_rng(0)
    gt = np.zeros((10, 10, 10), np.float32)
    gt.flat[rng.choice(1000, 6, replace=False)] = 1
    states = degradation_states(gt, "flip", rng.permutation(1000), 12)
    a = transport_histograms(states.reshape(13, -1), "occ")
    b = np.repeat(transport_histograms(gt[None], "occ"), 13, 0)
    _, first = sinkhorn_cuboids(a[:1], b[:1])
    warm = SinkhornState(np.repeat(first.u, 12, 0), np.repeat(first.v, 12, 0), np.zeros(12, np.int64))
    _, st = sinkhorn_cuboids(a[1:], b[1:], warm=warm, accelerate=True, chain=12, give_up=True)
    assert st.stalled.any() and not st.stalled.all()
    assert np.all(st.iterations[st.stalled] < 500)
    vals = evaluate_states(gt, states, {"res": 0.1, "metrics": ("wd_occ",)})["wd_occ"]
    M = cost_matrix(10)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for s in range(13):
            ref, log = ot.sinkhorn2(a[s], b[s], M, 1.0, log=True)
            # solved exactly as POT (state 0, stalled states), or POT converged and the chain
            # met the same tolerance; rel 1e-6 because the study's column is float32
            if s == 0 or st.stalled[s - 1] or log["niter"] < 999:
                assert vals[s] == pytest.approx(ref, rel=1e-6), s
