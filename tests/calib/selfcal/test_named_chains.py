"""The paper's chain exactly (Horaud, Csurka & Demirdjian 2000: consecutive motions, eq. 20 as
written, the linear K of eq. 22, no bundle), each addition under its own name, and the planar-only
case of Corollary 1.2 (planar motions used as planar) against the conditions of Table II."""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.errors import InputError
from rigcal.calib.selfcal import SelfCalOptions, StereoView, self_calibrate
from rigcal.calib.selfcal import pipeline as pl
from rigcal.calib.selfcal.pipeline import ADDITIONS, CHAINS
from rigcal.drivers.sim import scenes as sc

SIZE = (512, 512)


def _rel(K, K_true):
    """|dα|, |dkα|, |du0|, |dv0| relative to α (eq. 27, Tables I–II), in %."""
    d = np.array([K[0, 0] - K_true[0, 0], K[1, 1] - K_true[1, 1], K[0, 2] - K_true[0, 2], K[1, 2] - K_true[1, 2]])
    return np.abs(d) / K_true[0, 0] * 100


def _omega_p4(G: list[np.ndarray]) -> np.ndarray:
    """ω (3, 3) of zero skew with Gᵀ ω G = ω, the least-squares null vector of the stacked system."""
    basis = []
    for idx in ((0, 0), (0, 2), (1, 1), (1, 2), (2, 2)):  # ω = [[w0, 0, w1], [0, w2, w3], [w1, w3, w4]]
        B = np.zeros((3, 3))
        B[idx] = B[idx[::-1]] = 1.0
        basis.append(B)
    rows = [np.stack([(Gi.T @ B @ Gi - B)[np.triu_indices(3)] for B in basis], axis=1) for Gi in G]
    w = np.linalg.svd(np.concatenate(rows))[2][-1]
    omega = sum(wi * B for wi, B in zip(w, basis, strict=True))
    return -omega if omega[2, 2] < 0 else omega


def _eq20_eq22_p4(H_n: list[np.ndarray], C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 20 as written (the stacked Hᵀ − I, its least singular vector, in the whitened frame C)
    and eq. 22 (G = H̄ − h aᵀ / a, det 1), then K from RRᵀ = I written on ω = K⁻ᵀK⁻¹ (P4), solved
    once and again in the frame of the first K (the conditioning ``metric.py`` states): (A (4,),
    K (3, 3)) in the normalised image frame."""
    Ci = np.linalg.inv(C)
    stack = np.concatenate([(C @ H @ Ci).T - np.eye(4) for H in H_n])
    A = C.T @ np.linalg.svd(stack)[2][-1]
    G = []
    for H in H_n:
        Gi = H[:3, :3] - np.outer(H[:3, 3], A[:3]) / A[3]
        G.append(Gi / np.cbrt(np.linalg.det(Gi)))
    K = np.eye(3)
    for _ in range(2):
        L = np.linalg.cholesky(_omega_p4([np.linalg.solve(K, Gi) @ K for Gi in G]))  # ω = L Lᵀ: K⁻¹ = Lᵀ
        Kc = np.linalg.inv(L.T)
        K = K @ Kc / Kc[2, 2]
    return A / A[3], K / K[2, 2]


@pytest.fixture(scope="module")
def general_views():
    rng = np.random.default_rng(31)
    scene = sc.orthogonal_charuco_scene()
    rig = sc.paper_rig()
    seq = sc.rig_motions(scene, rig, 3, "general", rng, distance_m=1.0)
    obs = sc.observe_points(scene, rig, seq.T_world_rig, 0.3, rng)
    return [StereoView(v.ids, v.q["cam0"], v.q["cam1"]) for v in obs], rig


def test_the_paper_chain_is_eq_20_and_eq_22_of_the_consecutive_motions_and_no_bundle(general_views, monkeypatch):
    views, rig = general_views

    def refuse(*_a, **_k):
        raise AssertionError("the paper's chain ran a bundle")

    for name in ("affine_bundle", "projective_bundle", "bundle_adjust_rig"):
        monkeypatch.setattr(pl, name, refuse)
    opt = SelfCalOptions.for_chain("paper")
    assert opt.chain == "paper" and opt.stages == [] and opt.pairs == "consecutive"
    r = self_calibrate(views, SIZE, SIZE, opt)
    assert r.stats["chain"] == "paper" and r.stats["stages"] == []
    assert r.stats["pairs"] == [(0, 1), (1, 2), (2, 3)] and r.bundle is None
    A, Kn = _eq20_eq22_p4(r.stats["H_normalised"], r.stats["conditioner"])
    A_got = r.stats["A_normalised"] * np.sign(r.stats["A_normalised"][3])
    assert np.allclose(A_got / A_got[3], A, rtol=1e-9, atol=1e-12)
    K = np.linalg.inv(r.stats["T_left"]) @ Kn
    assert np.allclose(r.K_left, K / K[2, 2], rtol=1e-9)
    assert np.allclose(r.linear.K_left, r.K_left, rtol=0, atol=0)  # nothing after the linear K
    # and it is a calibration, not only a formula: within the noise's reach of the truth (0.3 px)
    assert np.max(_rel(r.K_left, rig.cameras["cam0"][0].K())) < 5.0


@pytest.mark.parametrize("field_name,name", ADDITIONS)
def test_each_named_addition_runs_what_it_says_and_only_that(general_views, monkeypatch, field_name, name):
    views, _ = general_views
    calls = {k: 0 for k in ("affine_bundle", "projective_bundle", "bundle_adjust_rig")}
    for fn in calls:
        real = getattr(pl, fn)

        def counted(*a, _fn=fn, _real=real, **k):
            calls[_fn] += 1
            return _real(*a, **k)

        monkeypatch.setattr(pl, fn, counted)
    opt = SelfCalOptions.for_chain("paper", **{field_name: True})
    assert opt.stages == [name] and opt.chain == f"paper + {name}"
    r = self_calibrate(views, SIZE, SIZE, opt)
    assert r.stats["chain"] == f"paper + {name}" and r.stats["stages"] == [name]
    expected = {"affine_bundle": int(field_name == "affine_bundle"),
                "projective_bundle": int(field_name == "projective_bundle"),
                "bundle_adjust_rig": int(field_name == "bundle")}
    assert {k: min(v, 1) for k, v in calls.items()} == expected
    assert len(r.stats["pairs"]) == (6 if field_name == "all_pairs" else 3)  # 4 positions
    A_plain, _ = _eq20_eq22_p4(r.stats["H_normalised"], r.stats["conditioner"])
    A_got = r.stats["A_normalised"] / r.stats["A_normalised"][3]
    moved = float(np.max(np.abs(A_got - A_plain)))
    if field_name in ("reweight", "affine_bundle"):  # they change the plane of eq. 20
        assert moved > 1e-6
    else:  # the others keep eq. 20 as written on their motions
        assert moved < 1e-9
    if field_name == "bundle":
        assert r.bundle is not None and r.rms_left_px < r.stats["linear_rms_px"]
    else:
        assert r.bundle is None


def test_the_default_is_the_full_chain_and_names_say_so():
    assert SelfCalOptions().chain == "full" and SelfCalOptions().stages == [n for _, n in ADDITIONS]
    assert SelfCalOptions(bundle=False).chain == "paper + reweighting + affine bundle + projective bundle + all pairs"
    assert set(CHAINS) == {"paper", "full"}
    with pytest.raises(InputError, match="chain 'linear': use one of paper, full"):
        SelfCalOptions.for_chain("linear")


def _planar_scene(noise_free_seed: int):
    rng = np.random.default_rng(noise_free_seed)
    scene = sc.orthogonal_charuco_scene()
    rig = sc.paper_rig()
    seq = sc.rig_motions(scene, rig, 6, "planar", rng, distance_m=1.0)
    obs = sc.observe_points(scene, rig, seq.T_world_rig, 0.0, rng)
    return obs, rig, seq


def _with_noise(obs, sigma: float, eps: list[dict[str, np.ndarray]]) -> list[StereoView]:
    return [StereoView(v.ids, v.q["cam0"] + sigma * e["cam0"], v.q["cam1"] + sigma * e["cam1"])
            for v, e in zip(obs, eps, strict=True)]


def test_planar_only_case_six_planar_motions_in_six_distinct_planes():
    """Table II's case (6 planar motions in 6 distinct planes) by Corollary 1.2: the paper's chain
    uses the 6 captured motions, each a planar motion; with all pairs most of the 21 motions are
    compositions, general motions. The bound at 0.5 px is the first-order one of the noise: the
    same noise draw scaled by 10 moves K by about 10 times as much (the second-order part within
    a quarter of it). Table II's real-data figures (0.06–2.08 %) are compared per stage, over
    many trials, in ``make bench`` (``bench_selfcal.py``)."""
    obs, rig, seq = _planar_scene(41)
    K_true = rig.cameras["cam0"][0].K()
    K2_true = rig.cameras["cam1"][0].K()
    exact = self_calibrate(_with_noise(obs, 0.0, [v.q for v in obs]), SIZE, SIZE,
                           SelfCalOptions.for_chain("paper", robust=False))
    assert [m.type.value for m in exact.motions] == ["planar"] * 6
    assert np.max(_rel(exact.K_left, K_true)) < 1e-6 and np.max(_rel(exact.K_right, K2_true)) < 1e-6
    # six distinct motion planes: the true rotation axes pairwise more than 20° apart
    axes = np.asarray(seq.axes, float)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    cos = np.abs(axes @ axes.T)[np.triu_indices(6, 1)]
    assert np.degrees(np.arccos(cos.max())) > 20
    composed = self_calibrate(_with_noise(obs, 0.0, [v.q for v in obs]), SIZE, SIZE,
                              SelfCalOptions.for_chain("paper", all_pairs=True, robust=False))
    kinds = [m.type.value for m in composed.motions]
    assert len(kinds) == 21 and kinds.count("general") >= 12  # 13 on this draw: no longer planar
    # the noise: one draw ε, at 0.05 px and at 0.5 px (Table II's level); K's error is linear in it
    rng = np.random.default_rng(42)
    eps = [{c: rng.normal(size=v.q[c].shape) for c in ("cam0", "cam1")} for v in obs]
    small = self_calibrate(_with_noise(obs, 0.05, eps), SIZE, SIZE, SelfCalOptions.for_chain("paper"))
    large = self_calibrate(_with_noise(obs, 0.5, eps), SIZE, SIZE, SelfCalOptions.for_chain("paper"))
    assert large.stats["chain"] == "paper" and len(large.motions) == 6
    d_small = (np.array([small.K_left, small.K_right]) - np.array([K_true, K2_true])) / K_true[0, 0] * 100
    d_large = (np.array([large.K_left, large.K_right]) - np.array([K_true, K2_true])) / K_true[0, 0] * 100
    pick = (slice(None), [0, 1, 0, 1], [0, 1, 2, 2])
    predicted, got = 10 * d_small[pick], d_large[pick]
    # measured on this draw: errors up to 5.8 % of α at 0.5 px (v0; Table II: 0.84 % and 0.46 %),
    # 10 × the 0.05 px ones up to 5.5 %, apart by 1.05 % at most (the second-order part)
    assert np.max(np.abs(predicted)) > 0.5
    assert np.max(np.abs(got - predicted)) < 0.25 * np.max(np.abs(predicted)), (got, predicted)
