"""Metric kernels vs their peers, measured in the same run (issue 5).

POT runs with single-threaded BLAS (one cuboid per core, its natural use); mapqual runs
its kernels on all numba threads. Wall times on a shared machine are noisy: the CPU
times printed next to them tell how much work was done.

1. WD_occ on 1,000 random U_occ cuboids (n = 10) of a tree world: mapqual's batched
   separable Sinkhorn vs POT's ``ot.sinkhorn2`` per cuboid (timed on a subset), equal values.
2. WD_occ on consecutive one-voxel-different states (degradation study): chained, warm-started,
   over-relaxed solves vs POT cold per state.
3. DKL, COV, ACC, AHD, KAP per cuboid vs the thesis' Table 4.7 timings.
4. A whole 60 x 60 x 6 m map at 0.1 m, 1 m cuboids (21,600), all default metrics: extraction +
   Algorithm 1 wall time (target < 30 s).

World: the simulator's tree world (core.sim_world + mesh voxelisation) when available, else
random-walk 'trees'. The map is the reference degraded (missed hits, unknown space, one-voxel
blur, clutter). Run: ``.venv/bin/python benchmarks/bench_metrics.py [--quick] [--parts 3]``
(``--parts``: the sections to run, default 1234).
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from machine import print_machine, record  # benchmarks/machine.py

THESIS_US = {"dkl": 12.0, "cov": 230.0, "acc": 11.0, "ahd": 241.0, "kap": 5.0, "wd_occ": 137_000.0}


def tree_reference(size=60.0, height=6.0, res=0.1, seed=0):
    from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid

    try:
        from mapqual.core.reference.reference_grid import voxelize_mesh
        from mapqual.core.sim.world import generate_world

        t = time.perf_counter()
        w = generate_world("trees", 100, size, seed=seed)
        g = voxelize_mesh(
            w.mesh.vertices,
            w.mesh.triangles,
            res,
            bbox=(-size / 2, -size / 2, 0.0, size / 2, size / 2, height),
        )
        print(
            f"reference: simulator tree world (100 trees), voxelised in {time.perf_counter() - t:.1f} s, "
            f"grid {g.shape}"
        )
        return g
    except Exception as err:  # pragma: no cover - fallback when the simulator is absent
        print(f"reference: random-walk trees (simulator unavailable: {err})")
    rng = np.random.default_rng(seed)
    nx, nz = int(size / res), int(height / res)
    v = np.zeros((nx, nx, nz), np.float32)
    v[:, :, 0] = 1
    for _ in range(100):
        p = np.array([rng.integers(0, nx), rng.integers(0, nx), 0])
        for _ in range(2000):
            p = np.clip(
                p + rng.integers(-1, 2, 3) + np.array([0, 0, rng.random() < 0.3]), 0, [nx - 1, nx - 1, nz - 1]
            )
            v[tuple(p)] = 1
    return VoxelGrid(
        v, res, np.array([KEY_OFFSET - nx // 2, KEY_OFFSET - nx // 2, KEY_OFFSET]), kind="binary"
    )


def degraded_map(ref, seed=1):
    from mapqual.core.base.grid import VoxelGrid

    rng = np.random.default_rng(seed)
    occ = ref.values > 0.5
    p = np.full(ref.shape, np.nan, np.float32)
    p[rng.random(ref.shape) < 0.7] = 0.12
    blur = np.roll(occ, 1, axis=int(rng.integers(0, 3))) & (rng.random(ref.shape) < 0.2)
    p[blur] = 0.7
    hit = occ & (rng.random(ref.shape) < 0.75)
    p[hit] = 0.97
    p[rng.random(ref.shape) < 0.001] = 0.85
    return VoxelGrid(p, ref.res, ref.origin_key, kind="probability")


def timed(f, *a, repeat=1, **k):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        out = f(*a, **k)
        best = min(best, time.perf_counter() - t)
    return out, best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cuboids", type=int, default=1000)
    ap.add_argument(
        "--pot-subset", type=int, default=12, help="cuboids timed with POT (per-cuboid time extrapolated)"
    )
    ap.add_argument(
        "--chains", type=int, default=20, help="cuboids of the warm-start chain test (40 states each)"
    )
    ap.add_argument("--quick", action="store_true", help="smaller sizes for a smoke run")
    ap.add_argument("--parts", default="1234", help="which sections to run (digits 1-4, default all)")
    args = ap.parse_args()
    print_machine()
    if args.quick:
        args.cuboids, args.pot_subset, args.chains = 200, 4, 5
    fig: dict = {"quick": bool(args.quick)}  # recorded for benchmarks/perf_table.py

    import numba
    import ot
    from threadpoolctl import threadpool_limits

    from mapqual.core.quality import metrics as M
    from mapqual.core.quality.cuboids import extract_cuboids
    from mapqual.core.quality.sinkhorn import cost_matrix, sinkhorn_cuboids, transport_histograms

    print(f"numba threads: {numba.get_num_threads()}")
    ref = tree_reference()
    mp = degraded_map(ref)
    (cs, t_extract) = timed(extract_cuboids, mp, ref, 1.0)
    rng = np.random.default_rng(2)
    pool = np.flatnonzero(
        cs.occ & cs.observed & (cs.index[:, 2] >= 1)
    )  # above the ground layer: trees (and walls)
    rows = rng.choice(pool, min(args.cuboids, len(pool)), replace=False)
    gt, rec = cs.gt[rows], cs.rec[rows]
    print(
        f"{len(cs)} cuboids, {int(cs.occ.sum())} in U_occ; sample of {len(rows)} U_occ cuboids "
        f"above the ground, n_gt median {int(np.median(cs.n_gt[rows]))}"
    )
    M.compute_metrics(gt[:4], rec[:4], 0.1, metrics="all")  # compile / load the kernels
    Mc = cost_matrix(10)

    # 1. WD_occ vs POT -------------------------------------------------------------
    if "1" in args.parts:
        (vals, state), t_wd = timed(M.wasserstein, gt, rec, observed=True)
        sub = np.arange(min(args.pot_subset, len(rows)))
        t = time.perf_counter()
        with warnings.catch_warnings(), threadpool_limits(1):
            warnings.simplefilter("ignore")
            ref_vals = np.array(
                [
                    ot.sinkhorn2(
                        transport_histograms(rec[i : i + 1], "occ")[0],
                        transport_histograms(gt[i : i + 1], "occ")[0],
                        Mc,
                        1.0,
                    )
                    for i in sub
                ]
            )
        t_pot = (time.perf_counter() - t) / len(sub)
        rel = np.max(np.abs(vals[sub] - ref_vals) / ref_vals)
        per = t_wd / len(rows)
        print("\n== WD_occ, cold (exact POT iteration)")
        print(
            f"mapqual {per * 1e3:.3f} ms/cuboid (batch of {len(rows)}, "
            f"mean {state.iterations.mean():.0f} iterations); "
            f"POT sinkhorn2 {t_pot * 1e3:.1f} ms/cuboid; ratio {t_pot / per:.1f}x (target >= 30x); "
            f"max rel. diff {rel:.1e}"
        )
        print(f"vs thesis Table 4.7 (137 ms): {THESIS_US['wd_occ'] * 1e-6 / per:.0f}x")
        capped = state.iterations >= 1000
        fig["wd"] = {"cuboids": len(rows), "ms": per * 1e3, "pot_ms": t_pot * 1e3, "ratio": t_pot / per}
        fig["wd"].update(max_rel_diff=float(rel), pot_capped_share=float(capped.mean()))
        print(
            f"POT's iteration runs to its 1000-iteration cap (unconverged) on {capped.mean():.0%} "
            "of these cuboids: "
            f"{state.iterations[capped].sum() / state.iterations.sum():.0%} of the iterations"
        )
        fast, t_fast = timed(
            M.compute_metrics, gt, rec, 0.1, metrics=("wd",), observed=True, wd_accelerate=True
        )
        d = np.abs(fast["wd_occ"] - vals) / vals
        off = d > 1e-6
        print(
            f"--wd-accelerate (WD_occ and WD_free: {t_fast / len(rows) * 1e3:.3f} ms/cuboid): "
            f"max rel. diff to POT's iteration {d[~capped].max():.1e} where POT converges; "
            f"{int(off.sum())} cuboids differ by > 1e-6, "
            f"{int((off & capped & (fast['wd_occ_iter'] < 1000)).sum())} of them where POT is capped "
            f"and the accelerated solve converged; {int((fast['wd_occ_iter'] >= 1000).sum())} redone as POT"
        )
        conv, t_conv = timed(
            M.compute_metrics, gt, rec, 0.1, metrics=("wd",), observed=True, wd_solver="converged"
        )
        pot, t_pot_all = timed(M.compute_metrics, gt, rec, 0.1, metrics=("wd",), observed=True)
        dc = np.abs(conv["wd_occ"] - pot["wd_occ"]) / pot["wd_occ"]
        print(
            f"--wd-solver converged (WD_occ and WD_free: {t_conv / len(rows) * 1e3:.3f} ms/cuboid) vs pot "
            f"({t_pot_all / len(rows) * 1e3:.3f} ms/cuboid): ratio {t_conv / t_pot_all:.1f}x the time; "
            f"mean {conv['wd_occ_iter'].mean():.0f} vs {pot['wd_occ_iter'].mean():.0f} iterations (WD_occ), "
            f"max {conv['wd_occ_iter'].max()}; max rel. diff {dc[pot['wd_occ_iter'] < 1000].max():.1e} "
            f"where POT converges, {dc[pot['wd_occ_iter'] >= 1000].max(initial=0):.1e} where it is capped; "
            f"{int((conv['wd_occ_iter'] >= M.WD_SAFETY_MAX_ITER).sum())} at the safety cap"
        )
        fig["wd_converged"] = {
            "time_ratio": t_conv / t_pot_all,
            "iter_mean": float(conv["wd_occ_iter"].mean()),
            "pot_iter_mean": float(pot["wd_occ_iter"].mean()),
            "iter_max": int(conv["wd_occ_iter"].max()),
            "max_rel_diff_converged": float(dc[pot["wd_occ_iter"] < 1000].max()),
            "pot_capped_share": float((pot["wd_occ_iter"] >= 1000).mean()),
            "at_safety_cap": int((conv["wd_occ_iter"] >= M.WD_SAFETY_MAX_ITER).sum()),
        }

    # 2. warm-started chains ----------------------------------------------------
    if "2" in args.parts:
        states, gts = [], []
        for c in range(min(args.chains, len(rows))):
            s = rec[c].reshape(-1).copy()
            perm = rng.permutation(s.size)
            seq = [s.copy()]
            for i in range(40):
                s[perm[i]] = 1.0
                seq.append(s.copy())
            states.append(np.array(seq))
            gts.append(np.broadcast_to(gt[c].reshape(-1), (41, s.size)))
        t_chain = t_plain = 0.0
        it_chain = it_plain = 0
        chain_vals, plain_vals = [], []
        # compile / load the chained kernel outside the timing (a fresh machine has no numba cache yet)
        sinkhorn_cuboids(
            transport_histograms(states[0][:2], "occ"),
            transport_histograms(gts[0][:2], "occ"),
            chain=True,
            accelerate=True,
        )
        for st, g in zip(states, gts):
            a, b = transport_histograms(st, "occ"), transport_histograms(g, "occ")
            (v, s1), dt = timed(sinkhorn_cuboids, a, b, chain=True, accelerate=True)
            t_chain += dt
            it_chain += s1.iterations.sum()
            chain_vals.append(v)
            (v0, s0), dt = timed(sinkhorn_cuboids, a, b)
            t_plain += dt
            it_plain += s0.iterations.sum()
            plain_vals.append(v0)
        n_states = sum(len(s) for s in states)
        a0 = transport_histograms(states[0][::10], "occ")
        b0 = transport_histograms(gts[0][::10], "occ")
        t = time.perf_counter()
        with warnings.catch_warnings(), threadpool_limits(1):
            warnings.simplefilter("ignore")
            pot_chain = np.array([ot.sinkhorn2(a0[i], b0[i], Mc, 1.0) for i in range(len(a0))])
        t_pot_state = (time.perf_counter() - t) / len(a0)
        relc = np.max(np.abs(chain_vals[0][::10] - pot_chain) / pot_chain)
        print("\n== WD_occ on consecutive one-voxel-different states (degradation study)")
        print(
            f"{len(states)} chains x 41 states: chained warm starts + over-relaxation "
            f"{t_chain / n_states * 1e3:.3f} ms/state ({it_chain / n_states:.0f} iterations), "
            f"cold batch {t_plain / n_states * 1e3:.3f} ms/state ({it_plain / n_states:.0f} iterations)"
        )
        print(
            f"POT cold {t_pot_state * 1e3:.1f} ms/state; "
            f"ratio warm {t_pot_state / (t_chain / n_states):.0f}x (target >= 100x), "
            f"cold {t_pot_state / (t_plain / n_states):.0f}x; max rel. diff warm vs POT {relc:.1e}"
        )

    # 3. the other metrics -------------------------------------------------------
    if "3" in args.parts:
        print(
            "\n== other metrics, per cuboid, batch of",
            len(rows),
            "(one metric per call, input check included;",
        )
        print(
            "   best of 25 rounds, each round timing every metric on 1 and on all threads: "
            "the machine's speed"
        )
        print("   drifts by up to 2x within minutes, interleaving keeps the comparisons fair)")
        threads = numba.get_num_threads()
        names = ("dkl", "cov", "acc", "ahd", "kap")
        best = {(nm, th): np.inf for nm in names for th in (1, threads)}
        for rnd in range(25):
            for th in (1, threads):
                numba.set_num_threads(th)
                for nm in names[rnd % 5 :] + names[: rnd % 5]:  # rotated: no metric always follows AHD
                    t = time.perf_counter()
                    M.compute_metrics(gt, rec, 0.1, metrics=(nm,), observed=True)
                    best[nm, th] = min(best[nm, th], time.perf_counter() - t)
        numba.set_num_threads(threads)
        for name in names:
            per = {th: best[name, th] / len(rows) * 1e6 for th in (1, threads)}
            print(
                f"{name.upper():4s} {per[1]:8.2f} us/cuboid on 1 thread ({per[threads]:.2f} on {threads}); "
                f"thesis {THESIS_US[name]:4.0f} us; ratio {THESIS_US[name] / per[1]:6.1f}x on 1 thread, "
                f"{THESIS_US[name] / per[threads]:6.1f}x on {threads} (target >= 10x)"
            )
        # in-run peers on the same cuboids, one thread: DKL's formula in vectorised numpy (SciPy's
        # rel_entr twice), KAP's counts in vectorised numpy, AHD with scipy's cKDTree (100 cuboids)
        from scipy.spatial import cKDTree
        from scipy.special import rel_entr

        def numpy_dkl():
            m = M.SATURATION
            p = np.clip(rec.reshape(len(rec), -1).astype(np.float64), m, 1 - m)
            g = np.clip(gt.reshape(len(gt), -1).astype(np.float64), m, 1 - m)
            return (rel_entr(p, g) + rel_entr(1 - p, 1 - g)).sum(axis=1)

        def numpy_kap():
            o = gt.reshape(len(gt), -1) > 0.5
            x = rec.reshape(len(rec), -1).astype(np.float64) > 0.8
            N = o.shape[1]
            tp = (o & x).sum(1)
            fp = x.sum(1) - tp
            fn = o.sum(1) - tp
            tn = N - tp - fp - fn
            f_c = ((tn + fn) * (tn + fp) + (fp + tp) * (fn + tp)) / N
            with np.errstate(invalid="ignore", divide="ignore"):
                return np.where(f_c == N, 1.0, (tp + tn - f_c) / (N - f_c))

        few = slice(0, min(100, len(rows)))

        def kdtree_ahd():
            out = []
            for g, r in zip(gt[few], rec[few]):
                G, R = np.argwhere(g > 0.5) * 0.1, np.argwhere(r.astype(np.float64) > 0.8) * 0.1
                if len(G) and len(R):
                    out.append(max(cKDTree(G).query(R)[0].mean(), cKDTree(R).query(G)[0].mean()))
                else:
                    out.append(np.nan)
            return np.array(out)

        numba.set_num_threads(1)
        for name, peer, sel, rep in (
            ("dkl", numpy_dkl, slice(None), 5),
            ("kap", numpy_kap, slice(None), 5),
            ("ahd", kdtree_ahd, few, 3),
        ):
            v_pe, dt_pe = timed(peer, repeat=rep)
            col = {"dkl": "dkl", "kap": "kap@0.8", "ahd": "ahd@0.8"}[name]
            v_mq, dt_mq = timed(
                lambda sel=sel, name=name, col=col: M.compute_metrics(
                    gt[sel], rec[sel], 0.1, metrics=(name,), observed=True
                )[col],
                repeat=25,
            )
            ok = np.isfinite(v_pe)
            diff = np.max(np.abs(v_mq[ok] - v_pe[ok]) / np.maximum(np.abs(v_pe[ok]), 1e-300))
            label = {"dkl": "numpy/SciPy rel_entr", "kap": "numpy counts", "ahd": "scipy cKDTree"}[name]
            print(
                f"{name.upper()} vs {label}: {dt_pe / len(v_pe) * 1e6:.2f} us/cuboid; "
                f"mapqual {dt_mq / len(v_mq) * 1e6:.2f} on 1 thread, "
                f"ratio {dt_pe / dt_mq * len(v_mq) / len(v_pe):.1f}x; max rel. diff {diff:.1e}"
            )
        numba.set_num_threads(threads)
        _, dt = timed(
            lambda: M.compute_metrics(
                gt, rec, 0.1, metrics=("cov", "acc", "ahd", "kap", "dkl", "l1"), observed=True
            ),
            repeat=5,
        )
        print(
            f"all non-WD metrics in one compute_metrics call: {dt / len(rows) * 1e6:.1f} us/cuboid "
            f"(thesis: {sum(THESIS_US[k] for k in ('dkl', 'cov', 'acc', 'ahd', 'kap')):.0f} us "
            "for these five)"
        )

    # 4. the whole map ------------------------------------------------------------
    if "4" in args.parts:
        print(f"\n== whole map {ref.shape} voxels, 1 m cuboids, default metrics (cov,acc,ahd,kap,dkl,wd,l1)")
        t = time.perf_counter()
        cs_all = extract_cuboids(mp, ref, 1.0)
        t_ext = time.perf_counter() - t
        _, t_rest = timed(M.evaluate_cuboids, cs_all, metrics=("cov", "acc", "ahd", "kap", "dkl", "l1"))
        print(
            f"of which: cuboid extraction {t_ext:.1f} s, every metric but WD {t_rest:.1f} s "
            "(the rest is the Sinkhorn solves)"
        )
        for accel in (False, True):
            t, c = time.perf_counter(), time.process_time()
            cs_all = extract_cuboids(mp, ref, 1.0)
            table = M.evaluate_cuboids(cs_all, wd_accelerate=accel)
            t_map, c_map = time.perf_counter() - t, time.process_time() - c
            label = "--wd-accelerate" if accel else "exact POT iteration"
            if not accel:
                fig["whole_map"] = {"wall": t_map, "cpu": c_map, "cuboids": len(cs_all)}
            print(
                f"{len(cs_all)} cuboids ({int(cs_all.occ.sum())} U_occ), {label}: {t_map:.1f} s wall, "
                f"{c_map:.1f} s CPU (target < 30 s wall; ratio {30.0 / t_map:.2f}x); "
                f"median AHD {np.nanmedian(table['ahd@0.8']):.3f} m, "
                f"median WD_occ {np.nanmedian(table['wd_occ']):.3f}"
            )
            sel = cs_all.occ & cs_all.observed
            for kind in ("occ", "free"):
                it = table[f"wd_{kind}_iter"][sel]
                print(
                    f"   WD_{kind}: {it.mean():.0f} Sinkhorn iterations per observed U_occ cuboid, "
                    f"{int(it.sum())} in all; {int((it >= M.WD_MAX_ITER).sum())} of {int(sel.sum())} cuboids "
                    f"({(it >= M.WD_MAX_ITER).mean():.0%}) at the {M.WD_MAX_ITER}-iteration cap "
                    f"({it[it >= M.WD_MAX_ITER].sum() / max(it.sum(), 1):.0%} of the iterations)"
                )
                if not accel and kind == "occ":
                    fig["whole_map"]["occ_capped_share"] = float((it >= M.WD_MAX_ITER).mean())
    if len(fig) > 1:  # parts not run keep their figures from the last run
        print(f"figures written to {record('bench_metrics', fig, merge=True)}")


if __name__ == "__main__":
    main()
