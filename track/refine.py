"""Local refinement after the last annealing layer: a batched compass (pattern) search.

The annealed particle filter ends with a cloud of particles around the likelihood's minimum; its
weighted mean is closer than any one particle, but measured on the full image it stays above the
ground-truth pose's energy (on held-out walks every frame did: the search, not the likelihood, was
short). A few steps of deterministic local search from the mean close that gap, as Gall et al.
(IJCV 2010) follow stochastic global optimisation with local optimisation.

``pattern_search(energy, x0, step, iterations)``: in each iteration the ``2 D`` poses one step
up and down each DOF are evaluated in one batch, together with the move that takes every DOF's
better step at once and half of it; the best of these replaces the current pose if it lowers the
energy, and each DOF whose steps lowered nothing halves its step. ``energy`` maps poses ``(M, 25)`` to ``(M,)``; the
candidates are folded into the joint limits (``track.temporal.reflect``). No randomness.
"""
from __future__ import annotations

import time
from typing import Callable, NamedTuple

import numpy as np

from recon.skeleton import DOF_GROUPS, DOF_INDEX, SEGMENT_INDEX

from .sampling import body_region
from .temporal import reflect

# each limb's DOF columns and the segments whose vertices show it
LIMB_PARTS = {
    "larm": (DOF_GROUPS["larm"], ("l_upperarm", "l_forearm")),
    "rarm": (DOF_GROUPS["rarm"], ("r_upperarm", "r_forearm")),
    "lleg": (DOF_GROUPS["lleg"], ("l_thigh", "l_shin")),
    "rleg": (DOF_GROUPS["rleg"], ("r_thigh", "r_shin")),
}


class RefineResult(NamedTuple):
    """What ``pattern_search`` returns: the best ``pose`` (D,) (25 for a pose), its ``energy`` and the start's, the
    number of poses evaluated and of iterations that moved the pose."""
    pose: np.ndarray          # (25,)
    energy: float
    start_energy: float
    evaluations: int
    accepted: int             # iterations that moved the pose


def pattern_search(energy: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, step: np.ndarray, iterations: int, *,
                   fold: Callable[[np.ndarray], np.ndarray] = reflect) -> RefineResult:
    """Compass search from ``x0 (D,)`` with per-DOF ``step (D,)`` (0: that DOF stays) for
    ``iterations`` batches (see the module docstring)."""
    x = np.asarray(x0, float).copy()
    step = np.asarray(step, float).copy()
    if step.shape != x.shape or np.any(step < 0):
        raise ValueError(f"step must be {x.shape} and >= 0")
    dofs = np.flatnonzero(step > 0)
    e0 = float(energy(x[None])[0])
    e, n_eval, accepted = e0, 1, 0
    for _ in range(iterations):
        if len(dofs) == 0:
            break
        D = np.zeros((len(dofs), len(x)))
        D[np.arange(len(dofs)), dofs] = step[dofs]
        cand = fold(np.concatenate([x + D, x - D]))
        ec = energy(cand)
        up, down = ec[:len(dofs)], ec[len(dofs):]
        delta = np.zeros_like(x)
        better_up = (up < down) & (up < e)
        better_down = ~better_up & (down < e)
        delta[dofs] = np.where(better_up, step[dofs], np.where(better_down, -step[dofs], 0.0))
        combo = fold(np.stack([x + delta, x + 0.5 * delta]))
        eb = energy(combo)
        n_eval += len(cand) + len(combo)
        options = np.concatenate([eb, ec])
        k = int(np.argmin(options))
        step[dofs[~(better_up | better_down)]] *= 0.5      # a DOF that found nothing looks closer
        if options[k] < e:
            x = combo[k] if k < 2 else cand[k - 2]
            e = float(options[k])
            accepted += 1
    return RefineResult(x, e, e0, n_eval, accepted)


def refine_estimate(energy, grid, level, est: np.ndarray, *, step: np.ndarray, iterations: int, pixels: str = "region",
                    sigma_px: float = 24.0, stride: int = 1, limbs: int = 0) -> tuple[RefineResult, dict]:
    """``pattern_search`` from the weighted mean ``est`` (25,) with ``energy`` (a
    ``track.energy.ParticleEnergy``) on ``level`` (the working level): over the blocks of ``grid``
    within ``sigma_px`` of the estimate's projection (``pixels="region"``) or every pixel
    (``"full"``), every ``stride``-th pixel in x and y; first step ``step`` (25,) per DOF. Returns
    the search's result and its diagnostics (start and end energies, evaluations, seconds).
    ``limbs`` > 0: then ``refine_limbs`` for that many iterations, guarded by the same energy."""
    if pixels == "region":
        uv = energy.project(est)[0]                              # (C, V, 2)
        region = [body_region(grid, uv[c], sigma_px) for c in range(len(uv))]
    else:
        region = None if stride == 1 else energy.all_pixels()   # None: the whole image (ParticleEnergy.full)
    if stride > 1:
        W = energy.shape[2]
        region = [p[((p // W) % stride == 0) & ((p % W) % stride == 0)] for p in region]
    t0 = time.perf_counter()
    score = ((lambda p: energy.full(p, level).energies) if region is None else
             (lambda p: energy(p, level, region, errors=False).energies))
    ref = pattern_search(score, est, step, iterations)
    extra = {}
    if limbs:
        pose, e, extra["limbs"] = refine_limbs(energy, grid, level, ref.pose, step=step, iterations=limbs,
                                               sigma_px=sigma_px, guard=score)
        ref = ref._replace(pose=pose, energy=e)
    return ref, {**search_record(ref), "seconds": round(time.perf_counter() - t0, 4), **extra}


def search_record(ref: RefineResult) -> dict:
    """What a frame's record keeps of a ``pattern_search``: start and end energies, evaluations, accepted moves."""
    return {"energy_start": ref.start_energy, "energy": ref.energy, "evaluations": ref.evaluations,
            "accepted": ref.accepted}


def refine_limbs(energy, grid, level, pose: np.ndarray, *, step: np.ndarray, iterations: int, sigma_px: float,
                 guard: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, float, dict]:
    """Each limb (``LIMB_PARTS``) in turn searched by ``pattern_search`` over its own DOFs on the
    pixels near its own projection (the blocks within ``sigma_px`` of its segments' vertices at
    ``pose``), where the limb is a large part of what the energy compares, not a few per cent of
    the view; a limb's move is kept only when ``guard(poses (n, 25)) -> (n,)`` (the refinement's
    whole-body energy) is no higher there. Returns the pose, its ``guard`` energy and a record per
    limb (start and end energies on its pixels, whether the move was kept)."""
    pose = np.asarray(pose, float).copy()
    seg = np.argmax(energy.template.weights, axis=1)
    g0 = float(guard(pose[None])[0])
    record = {}
    for limb, (dofs, segments) in LIMB_PARTS.items():
        verts = np.flatnonzero(np.isin(seg, [SEGMENT_INDEX[n] for n in segments]))
        if len(verts) < 10:
            continue
        uv = energy.project(pose[None])[0][:, verts]                 # (C, n, 2)
        region = [body_region(grid, uv[c], sigma_px) for c in range(len(uv))]
        s = np.zeros_like(pose)
        cols = [DOF_INDEX[d] for d in dofs]
        s[cols] = step[cols]
        ref = pattern_search(lambda p: energy(p, level, region, errors=False).energies, pose, s, iterations)
        kept = False
        if ref.energy < ref.start_energy:
            g = float(guard(ref.pose[None])[0])
            if g <= g0:
                pose, g0, kept = ref.pose, g, True
        record[limb] = {"energy_start": round(ref.start_energy, 6), "energy": round(ref.energy, 6), "kept": kept}
    return pose, g0, record


def limb_grid_search(score: Callable[[np.ndarray], np.ndarray], pose: np.ndarray, *, step: np.ndarray,
                     iterations: int, top: int = 1) -> tuple[np.ndarray, dict]:
    """A lost limb looked for far from where the search left it: each limb's DOFs set to every
    configuration of its grid (``recon.register.limb_grids``: 225 for an arm, 20 for a leg; the
    rest of the body held), all scored by ``score(poses (n, 25)) -> (n,)`` (the full-image
    energy), the ``top`` best refined by ``pattern_search`` over that limb's DOFs
    (``LIMB_PARTS``), and the best result kept if its energy is lower than the current pose's.
    The compass search from the current pose competes too, so a held limb is only polished.
    Returns the pose and a record per limb (energies before and after, whether it moved)."""
    from recon.register import limb_grids

    pose = np.asarray(pose, float).copy()
    e = float(score(pose[None])[0])
    record = {}
    for cols, grid in limb_grids().items():
        cols = list(cols)
        limb = next(k for k, (dofs, _) in LIMB_PARTS.items() if DOF_INDEX[dofs[0]] in cols)
        free = [DOF_INDEX[d] for d in LIMB_PARTS[limb][0]]
        trial = np.repeat(pose[None], len(grid), axis=0)
        trial[:, cols] = grid
        trial = reflect(trial)
        E = np.asarray(score(trial), float)
        s = np.zeros_like(pose)
        s[free] = step[free]
        starts = [pose] + [trial[k] for k in np.argsort(E, kind="stable")[:top]]
        results = [pattern_search(score, x0, s, iterations) for x0 in starts]
        best = min(results, key=lambda r: r.energy)
        moved = best.energy < e and best is not results[0]
        record[limb] = {"energy_start": round(e, 6), "grid_best": round(float(E.min()), 6),
                        "energy": round(min(best.energy, e), 6), "moved": bool(moved)}
        if best.energy < e:
            pose, e = best.pose, best.energy
    return pose, record


def hold_limbs(score: Callable[[np.ndarray], np.ndarray], pose: np.ndarray, held: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Each limb (``LIMB_PARTS``) in turn given its DOFs from ``held`` (25,), the last frame's
    estimate, and kept so where ``score(poses (n, 25)) -> (n,)`` (the full-image energy) is lower:
    a limb the annealing let wander (its pixels are a few per cent of a view) goes back to where it
    was, which a limb grid may just have found. Returns the pose and the limbs taken from ``held``."""
    pose = np.asarray(pose, float).copy()
    e = float(score(pose[None])[0])
    kept = []
    for limb, (dofs, _) in LIMB_PARTS.items():
        cols = [DOF_INDEX[d] for d in dofs]
        if np.allclose(pose[cols], held[cols]):
            continue
        trial = pose.copy()
        trial[cols] = held[cols]
        et = float(score(trial[None])[0])
        if et < e:
            pose, e = trial, et
            kept.append(limb)
    return pose, kept


def polish(energy, grid, levels: dict, images: np.ndarray, est: np.ndarray, x: np.ndarray, cfg, step: np.ndarray, *,
           limb_grid: bool = False, held: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, dict | None]:
    """What follows the last annealing layer (``cfg`` an ``APFConfig``): ``refine_estimate`` when
    ``cfg.refine_iterations`` > 0, then with ``limb_grid`` the ``limb_grid_search`` on the
    full-image energy, then with ``cfg.limb_hold`` ``hold_limbs`` from ``held`` (25,) (the last
    frame's estimate), then ``cfg.polish_iterations`` of ``pattern_search`` on the full-image
    energy (first step half of ``step``), all at the working level (``levels[(1.0, 0.0)]``, made
    here if missing); the refinement and the grid start with ``step`` (25,). The particles ``x``
    move with the estimate. Returns (estimate, particles, record or None)."""
    if not (cfg.refine_iterations or limb_grid or cfg.polish_iterations or (cfg.limb_hold and held is not None)):
        return est, x, None
    if (1.0, 0.0) not in levels:
        levels[(1.0, 0.0)] = energy.level(images)
    level = levels[(1.0, 0.0)]

    def full(P):
        return energy.full(P, level).energies

    record: dict = {}
    with energy.clock("refining"):
        new = est
        if cfg.refine_iterations:
            ref, record = refine_estimate(energy, grid, level, est, step=step, iterations=cfg.refine_iterations,
                                          pixels=cfg.refine_pixels, sigma_px=cfg.sigma_px, stride=cfg.refine_stride,
                                          limbs=cfg.refine_limbs)
            new = ref.pose
        if limb_grid:
            new, record["limb_grid"] = limb_grid_search(full, new, step=step, iterations=cfg.limb_grid_iterations)
        if cfg.limb_hold and held is not None:
            new, record["limb_hold"] = hold_limbs(full, new, held)
        if cfg.polish_iterations:
            ref = pattern_search(full, new, 0.5 * step, cfg.polish_iterations)
            new, record["polish"] = ref.pose, search_record(ref)
    return new, reflect(x + (new - est)), record
