"""Mutation check: does the test suite catch deliberate bugs in the method?

    .venv/bin/python benchmarks/mutation_check.py [--only ID ...] [--work DIR] [--list]

Each mutation below is one deliberate bug of the kind issue 15 lists (a frozen tracker, no
resampling, an unweighted estimate, gradual sampling that ignores the block errors, MI from the L
channel alone, a silhouette energy with one term, baking without the cos^2 weight, unseen
vertices left black, affine colour interpolation, TOML units ignored, eval against the previous
frame's truth, resume accepting other settings, ...). The repository is copied once into --work
(without .git, the virtual environment or outputs); for each mutation the one file is restored,
the exact source snippet replaced (refused unless it occurs as expected), and the tests that
should catch it run with this environment's Python against the copy (``pytest -x``). A mutation
is *killed* when those tests fail, *survived* when they pass. Printed: one line per mutation and
the score (killed / all); the exit status is 1 when any survived.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# (id, file, old snippet, new snippet, occurrences, tests: pytest node ids or -k expressions)
MUTATIONS = [
    ("frozen-tracker", "track/apf.py",
     "        return FrameResult(est, ParticleSet(x, last.weights), diags, self.energy.clock.take(), refined, recovered)",
     "        return FrameResult(estimate, ParticleSet(x, last.weights), diags, self.energy.clock.take(), refined, recovered)", 1,
     ["tests/test_tracking.py::test_tracking_follows_the_subject_and_resumes_identically"]),
    ("no-resampling", "track/apf.py",
     "    idx = systematic_resample(w, rng)", "    idx = np.arange(len(w))", 1,
     ["tests/test_tracking.py::test_the_perturbation_resamples_by_weight_then_diffuses"]),
    ("resample-best-only", "track/annealing.py",
     "    return np.minimum(np.searchsorted(c, u, side=\"right\"), len(w) - 1)",
     "    return np.full(n, int(np.argmax(w)))", 1,
     ["tests/test_annealing.py"]),
    ("unweighted-estimate", "track/apf.py",
     "        est = reflect(weighted_mean(x, last.weights))", "        est = reflect(x.mean(0))", 1,
     ["tests/test_tracking.py::test_refinement_lowers_the_energy_of_the_estimate_and_moves_the_particles"]),
    ("sampling-ignores-errors", "track/sampling.py",
     "        ratio = e / e.max() if e.max() > 0 else np.ones(grid.n_blocks)",
     "        ratio = np.ones(grid.n_blocks)", 1, ["tests/test_sampling.py"]),
    ("sampling-where-error-lowest", "track/sampling.py",
     "        ratio = e / e.max() if e.max() > 0 else np.ones(grid.n_blocks)",
     "        ratio = (e.max() - e) / e.max() if e.max() > 0 else np.ones(grid.n_blocks)", 1, ["tests/test_sampling.py"]),
    ("reversed-blur-schedule", "track/sampling.py",
     "                self.blur_first + (self.blur_last - self.blur_first) * t)",
     "                self.blur_last + (self.blur_first - self.blur_last) * t)", 1,
     ["tests/test_sampling.py", "tests/test_tracking.py::test_pyramid_levels_follow_the_blur_schedule"]),
    ("mi-L-channel-only", "track/likelihood.py",
     "        return 1.0 / np.maximum(self.view_mi(c, syn_lab, pixels, touched) @ self.mi.k, 1e-6)",
     "        return 1.0 / np.maximum(self.view_mi(c, syn_lab, pixels, touched)[:, :1] @ self.mi.k[:1], 1e-6)", 1,
     ["tests/test_tracking.py::test_each_channel_weight_matters"]),
    ("silhouette-miss-term-only", "track/likelihood.py",
     "        return 0.5 * (miss + extra)", "        return 0.5 * miss", 1,
     ["tests/test_tracking.py::test_silhouette_energy_terms_apart"]),
    ("no-pixel-errors", "track/energy.py",
     "    _distance_sums(lab, observed, out)\n    return out",
     "    return out", 1, ["tests/test_tracking.py::test_lab_distance_sums_kernel_equals_numpy"]),
    # cameras of different sizes (track.padding): padded pixels sampled, scored, or covered
    ("padding-sampled", "track/sampling.py",
     "[self.grid] * n_views if sizes is None else", "[self.grid] * n_views if True else", 1,
     ["tests/test_mixed_sizes.py", "-k", "no_padded_pixel or reaches_its_edge"]),
    ("padding-scored", "track/energy.py",
     "pixels, kept = own_pixels(pixels, self.levels.valid)", "pixels, kept = own_pixels(pixels, None)", 1,
     ["tests/test_mixed_sizes.py", "-k", "scores_as_its_camera_alone"]),
    ("padding-covered", "track/views.py",
     "    if sizes is None:\n        return [r.items", "    if True:\n        return [r.items", 1,
     ["tests/test_mixed_sizes.py", "-k", "scores_as_its_camera_alone"]),
    ("bake-no-cos2", "recon/bake.py",
     "        W[k, ok] = cos[ok] ** power", "        W[k, ok] = 1.0", 1, ["tests/test_texture.py", "tests/test_recon_build.py"]),
    ("bake-gains-kept", "recon/bake.py",
     "                sample = sample / np.asarray(gains)[k]", "                sample = sample", 1,
     ["tests/test_texture.py", "tests/test_recon_build.py"]),
    ("bake-unseen-black", "recon/bake.py",
     "        out[~seen] = out[seen][nn]", "        out[~seen] = 0.0", 1,
     ["tests/test_texture.py", "tests/test_recon_build.py"]),
    ("raster-affine-colours", "recon/raster.py",
     "r, g, bl = _shade(w0 * iz0 * d, w1 * iz1 * d, w2 * iz2 * d,", "r, g, bl = _shade(w0, w1, w2,", 1,
     ["tests/test_raster.py"]),
    ("raster-points-affine-colours", "recon/raster_points.py",
     "r, g, bl = _shade(w0 * iz0 * d, w1 * iz1 * d, w2 * iz2 * d, f, i0, i1, i2, colors, corner_uv,",
     "r, g, bl = _shade(w0, w1, w2, f, i0, i1, i2, colors, corner_uv,", 1,
     ["tests/test_raster.py::test_textured_raster_matches_its_reference_and_the_chosen_pixel_kernel"]),
    ("raster-covered-affine-colours", "recon/raster_points.py",
     "r, g, bl = _shade(w0 * iz0 * d, w1 * iz1 * d, w2 * iz2 * d, f, i0, i1, i2, colors,\n",
     "r, g, bl = _shade(w0, w1, w2, f, i0, i1, i2, colors,\n", 1,
     ["tests/test_raster.py::test_covered_pixel_lists_equal_the_whole_image_raster"]),
    ("covered-mi-keeps-background", "track/mi_covered.py",
     "                hst[i + 1, j + 1] -= fi * fj\n", "                hst[i + 1, j + 1] -= 0.0\n", 1,
     ["tests/test_tracking.py::test_mi_from_the_covered_pixels_equals_mi_over_the_whole_view"]),
    ("touched-shortcut-inverted", "track/mi.py",
     "        shared = ~checked(\"touched\"", "        shared = checked(\"touched\"", 1,
     ["tests/test_tracking.py::test_mi_told_where_the_surfaces_fall_equals_mi_that_compares_the_particles"]),
    ("toml-units-ignored", "recon/calibration.py",
     "    scale = _unit(units)\n    doc = read_toml_file(path, what=\"calibration file\")",
     "    scale = 1000.0\n    doc = read_toml_file(path, what=\"calibration file\")", 1, ["tests/test_calibration.py"]),
    ("eval-previous-truth", "track/evaluate.py",
     "    E = joint_errors(J, seq.gt_joints[fr])", "    E = joint_errors(J, seq.gt_joints[np.maximum(fr - 1, 0)])", 1,
     ["tests/test_tracking.py::test_eval_scores_known_poses_exactly"]),
    ("resume-any-settings", "track/run.py",
     "    if run_settings(out).get(\"digest\") != digest:",
     "    if False:", 1,
     ["tests/test_tracking.py::test_run_refuses_bad_frame_ranges_and_a_changed_template_on_resume"]),
    ("skinning-transposed", "recon/skinning.py",
     "    out = blend @ A.transpose(1, 3, 0, 2).reshape(-1, N * 3)",
     "    out = blend @ A.transpose(1, 2, 0, 3).reshape(-1, N * 3)", 1, ["tests/test_skinning.py"]),
    ("mi-shared-pixels-dropped", "track/mi.py",
     "            hst[:a, :b] = base[ch, :a, :b]", "            hst[:a, :b] = 0.0", 1,
     ["tests/test_tracking.py::test_binned_parzen_mi_agrees_with_the_exact_parzen_estimate"]),
    ("no-refinement-step", "track/refine.py",
     "        if options[k] < e:", "        if False:", 1, ["tests/test_refine.py"]),
    ("limb-refine-unguarded", "track/refine.py",
     "            if g <= g0:", "            if True:", 1, ["tests/test_refine.py"]),
    ("limb-grid-never-moves", "track/refine.py",
     "        if best.energy < e:", "        if False:", 1, ["tests/test_refine.py"]),
    ("polish-discarded", "track/refine.py",
     "            new, record[\"polish\"] = ref.pose, search_record(ref)\n",
     "            record[\"polish\"] = search_record(ref)\n", 1,
     ["tests/test_tracking.py::test_refinement_lowers_the_energy_of_the_estimate_and_moves_the_particles"]),
    ("hold-unscored", "track/refine.py",
     "        if et < e:\n            pose, e = trial, et\n", "        if True:\n            pose, e = trial, et\n", 1,
     ["tests/test_refine.py"]),
    ("limb-grid-unscored", "track/refine.py",
     "        starts = [pose] + [trial[k] for k in np.argsort(E, kind=\"stable\")[:top]]",
     "        starts = [pose] + [trial[k] for k in np.argsort(-E, kind=\"stable\")[:top]]", 1, ["tests/test_refine.py"]),
    ("arm-split-free", "recon/silhouette_fit.py",
     'LIMB_LENGTH_PAIRS = ((2 * SHAPE_PARTS.index("upperarm"), 2 * SHAPE_PARTS.index("forearm")),)',
     "LIMB_LENGTH_PAIRS = ()", 1,
     ["tests/test_body_fit.py::test_thick_straight_arms_keep_the_elbow_where_it_is"]),
    ("fixed-threshold", "recon/silhouette.py",
     "                        noise_factor: float = 4.0, contrast: float = 0.4, window: int = 5,",
     "                        noise_factor: float = 4.0, contrast: float = 0.0, window: int = 5,", 1,
     ["tests/test_silhouette.py",
      "tests/test_recon_build.py::test_a_template_from_the_hard_room_fits_the_true_silhouettes"]),
    ("masks-not-cut-to-the-hull", "recon/build.py",
     "    cap = _supported(cap, mesh, hull)\n", "", 1,
     ["tests/test_recon_build.py::test_a_template_from_the_hard_room_fits_the_true_silhouettes"]),
    ("hull-keeps-props", "recon/voxels.py",
     "                    bounds=None, say=None, subject_only: bool = True) -> Hull:",
     "                    bounds=None, say=None, subject_only: bool = False) -> Hull:", 1,
     ["tests/test_recon_build.py::test_a_template_from_the_hard_room_fits_the_true_silhouettes"]),
    # thirteenth session: texels coloured where the views agree (recon.bake_offsets)
    ("bake-offsets-ignored", "recon/bake.py",
     "    at = P if offsets is None else P + np.asarray(offsets, np.float64)[:, None] * normals", "    at = P", 1,
     ["tests/test_bake_offsets.py"]),
    ("offsets-unsmoothed", "recon/bake_offsets.py", "    for _ in range(rings):", "    for _ in range(0):", 1,
     ["tests/test_bake_offsets.py"]),
    ("spread-gains-kept", "recon/bake_offsets.py", "[:, :3] / g", "[:, :3]", 1, ["tests/test_bake_offsets.py"]),
    ("spread-unweighted", "recon/bake_offsets.py", "    W = np.asarray(weights, np.float64)",
     "    W = (np.asarray(weights) > 0).astype(np.float64)", 1, ["tests/test_bake_offsets.py"]),
    # eighth session: the bake rule, the shape check, and the reliability guards
    ("bake-grazing-views", "recon/bake.py",
     "        ok = vis & (cos > min_cos) & np.all(np.isfinite(uv), axis=1)",
     "        ok = vis & (cos > 0.15) & np.all(np.isfinite(uv), axis=1)", 1,
     ["tests/test_texture.py::test_grazing_views_do_not_colour_the_surface"]),
    ("shape-check-accepts-anything", "recon/arrays.py", "    if not ok:\n", "    if False:\n", 1,
     ["tests/test_arrays.py"]),
    ("outputs-over-inputs", "recon/fileio.py",
     "    guard = [Path(g).resolve() for g in protected]\n", "    guard = []\n", 1,
     ["tests/test_faults.py", "-k", "over_the_ or over_a_ or own_source or onto_meta"]),
    ("records-unchecked", "track/records.py",
     "    if pose.shape != (NDOF,) or not np.all(np.isfinite(pose)):", "    if False:", 1,
     ["tests/test_faults.py", "-k", "pose_nan or short_pose"]),
    ("run-json-edits-ignored", "track/records.py",
     "    if isinstance(d.get(\"state\"), int) and d[\"state\"] >= 5 and edited:", "    if False:", 1,
     ["tests/test_faults.py", "-k", "json_edited"]),
    ("eval-any-sequence", "track/records.py", "    if differ:\n", "    if False:\n", 1,
     ["tests/test_faults.py", "-k", "another_take"]),
    ("seam-switch-ignored", "track/chunks.py",
     '    return {"frames": common, "agreement_mm": [round(v, 2) for v in d], "switch": common[k],',
     '    return {"frames": common, "agreement_mm": [round(v, 2) for v in d], "switch": common[0],', 1,
     ["tests/test_batch.py::test_a_seam_switches_where_the_chunks_agree_best_and_the_stitch_follows_it"]),
    ("batch-chunks-not-resumed", "track/batch.py", "init=init, resume=True, progress=False,",
     "init=init, resume=False, progress=False,", 1,
     ["tests/test_batch.py::test_the_batch_equals_serial_runs_and_survives_a_killed_worker"]),
    ("qualisys-camera-not-turned", "recon/mocap_calib.py", "_HALF_TURN_X @ M, centre", "M, centre", 1,
     ["tests/test_calibration.py", "-k", "qca"]),
    ("frames-in-name-order", "track/media.py", "    order = sorted(files, key=lambda p: (num[p], p.name))",
     "    order = sorted(files)", 1, ["tests/test_fileio.py", "-k", "ordered"]),
    ("hull-distance-to-samples", "recon/quality.py",
     '    return {"template_to_hull_mean_mm": to_surface(a, hull_vertices, hull_faces),',
     '    return {"template_to_hull_mean_mm": to_surface(a, hull_vertices, hull_faces) + 3.0,', 1,
     ["tests/test_recon_build.py", "-k", "hull_distance"]),
    ("touched-lab-background-everywhere", "track/energy.py",
     "            src, i = (lab, m) if touched[p, k] else (untouched, k)",
     "            src, i = (untouched, k) if touched[p, k] else (untouched, k)", 1,
     ["tests/test_tracking.py", "-k", "touched_to_lab"]),
    ("start-grid-not-repeated", "track/autostart.py", "        again = limb_search(ref.pose, score)",
     "        again = ref.pose", 1, ["tests/test_refine.py", "-k", "grid_point"]),
    ("spread-not-annealed", "track/apf.py",
     "        std = np.maximum(cfg.spread_factor * weighted_std(x, w), cfg.spread_floor * sig0)",
     "        std = sig0", 1, ["tests/test_annealing.py", "-k", "perturbation"]),
    ("schedule-not-annealed", "track/apf.py", "        std = sig0 * np.sqrt(cfg.alpha ** layer)", "        std = sig0", 1,
     ["tests/test_annealing.py", "-k", "perturbation"]),
    ("no-distance-decay", "track/sampling.py",
     "    return np.where(d < s, 1.0, np.exp(-(d * d - s * s) / (2 * s * s)))", "    return np.ones_like(d)", 1,
     ["tests/test_sampling.py"]),
    ("kernel-for-another-grid", "track/mi.py", "    s = np.asarray(sigma, float) / np.asarray(h, float)",
     "    s = np.asarray(sigma, float) / (8 * np.asarray(h, float))", 1,
     ["tests/test_tracking.py::test_binned_parzen_mi_agrees_with_the_exact_parzen_estimate"]),
    ("bake-no-visibility", "recon/bake.py", "        ok = vis & (cos > min_cos)", "        ok = (cos > min_cos)", 1,
     ["tests/test_texture.py"]),
    ("nonrigid-raises", "recon/nonrigid.py",
     "    before = self_intersections(template.posed_vertices(pose)[0], template.faces)",
     "    raise RuntimeError(\"the non-rigid step broke\")", 1, ["tests/test_body_fit.py", "-k", "nonrigid"]),
    ("articulated-icp-skipped", "recon/register.py",
     "    pose = articulated_icp(t, pose, hull_pts, hull_normals, seed=seed, prior_pose=prior)", "    pass", 1,
     ["tests/test_recon_build.py", "-k", "meets_the_targets"]),
    ("articulated-icp-idle", "recon/register.py", "    for _, cols in _GROUPS:", "    for _, cols in _GROUPS[:0]:", 1,
     ["tests/test_body_fit.py", "-k", "articulated_icp"]),
    ("compare-first-metric-only", "recon/quality.py", "    for key, (better, t) in tol.items():",
     "    for key, (better, t) in list(tol.items())[:1]:", 1, ["tests/test_recon_build.py", "-k", "compare_flags or gate_cannot_pass"]),
    ("easymocap-R-before-Rot", "recon/easymocap.py",
     '            Rot = _mat(fe, f"Rot_{n}", extri, (3, 3), required=False)',
     '            Rot = None if not fe.getNode(f"R_{n}").empty() else _mat(fe, f"Rot_{n}", extri, (3, 3), required=False)', 1,
     ["tests/test_calibration.py"]),
    ("easymocap-folder-in-mm", "recon/calibration.py",
     'root / "extri.yml", units=units or "m", image_size', 'root / "extri.yml", units=units or "mm", image_size', 1,
     ["tests/test_calibration.py"]),
    ("bvh-x-rotation-flipped", "track/bvh.py", "                    rot_vals.append(vals[:, c])",
     "                    rot_vals.append(-vals[:, c] if axis == \"X\" else vals[:, c])", 1, ["tests/test_bvh_motion.py"]),
    ("moved-keeps-stale-fragments", "recon/raster_moved.py",
     "        while fixed_only and a < hi and is_moving[g, bface[a]]:",
     "        while False and a < hi and is_moving[g, bface[a]]:", 1,
     ["tests/test_moved.py::test_drawing_only_the_moved_faces_gives_the_whole_raster_bit_for_bit"]),
    ("moved-mi-keeps-the-base-sample", "track/mi_covered.py",
     "                _swap(hst, i, fi, j, fj, -1.0)", "                pass", 1,
     ["tests/test_moved.py::test_swapping_the_changed_pixels_into_the_base_histogram_gives_the_whole_view_mi"]),
    ("moved-segments-without-children", "track/moved.py",
     "        more = {s for s, seg in enumerate(SEGMENTS) if seg.parent in turned} - turned",
     "        more = set()", 1,
     ["tests/test_moved.py"]),
]


def copy_repo(dest: Path) -> None:
    skip = {".git", ".venv", ".venv-blender", "demo-out", "out", ".pytest_cache", "__pycache__"}
    shutil.copytree(ROOT, dest, ignore=lambda d, names: [n for n in names if n in skip or n.endswith(".egg-info")])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="+", help="mutation ids to run (default all)")
    ap.add_argument("--work", default="/tmp/mutation-check")
    ap.add_argument("--list", action="store_true", help="list the mutations and stop")
    a = ap.parse_args()
    chosen = [m for m in MUTATIONS if not a.only or m[0] in a.only]
    if a.list:
        for m in chosen:
            print(f"{m[0]:28s} {m[1]}  ->  {' '.join(m[5])}")
        return 0
    work = Path(a.work) / "repo"
    if work.exists():
        shutil.rmtree(work)
    copy_repo(work)
    env = dict(os.environ, PYTHONPATH=str(work), PYTHONDONTWRITEBYTECODE="1")
    killed, rows = 0, []
    for mid, rel, old, new, count, tests in chosen:
        target = work / rel
        original = (ROOT / rel).read_text()
        if original.count(old) != count:
            raise SystemExit(f"{mid}: the snippet occurs {original.count(old)} times in {rel}, expected {count}: "
                             "update the mutation to the code")
        target.write_text(original.replace(old, new))
        t0 = time.perf_counter()
        try:
            compiled = subprocess.run([sys.executable, "-m", "py_compile", str(target)], capture_output=True).returncode == 0
            if not compiled:
                raise SystemExit(f"{mid}: the mutated {rel} does not compile")
            r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
                               cwd=work, env=env, capture_output=True, text=True)
        finally:
            target.write_text(original)
        if r.returncode == 5:      # pytest selected no test: that proves nothing either way
            raise SystemExit(f"{mid}: no test was selected by {tests}")
        dead = r.returncode != 0
        killed += dead
        last = (r.stdout.strip().splitlines() or [""])[-1]
        rows.append((mid, dead))
        print(f"{mid:28s} {'killed' if dead else 'SURVIVED'}  ({time.perf_counter() - t0:.0f} s; {last})", flush=True)
    print(f"score: {killed}/{len(chosen)} mutations killed")
    return 0 if killed == len(chosen) else 1


if __name__ == "__main__":
    raise SystemExit(main())
