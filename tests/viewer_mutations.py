"""Mutations that the tests must catch -- swapped fields of the viewers and the code under
the tests that once could not fail (they passed on broken code): applies one at a time, runs the tests that must catch it,
restores the file, and prints one tab-separated line per (mutation, test): FAILS is good.

    .venv/bin/python tests/viewer_mutations.py [N ...]     # all, or only mutations N

Not collected by pytest (it edits source files while it runs; it restores each one in `finally`).
"""
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
M = [
 ("Rerun logs mono_depth as the depth entity", "dsviz/rerun/entities.py",
  '''        rec.log(f"{cam}/{k}", rr.DepthImage(s[k].astype(np.float16)''',
  '''        rec.log(f"{cam}/{k}", rr.DepthImage(s["mono_depth" if k == "depth" else k].astype(np.float16)  # MUTATION
                ''',
  ["tests/test_rerun_log.py::test_recording_values_are_the_products_of_the_right_fields"]),
 ("all three matching curves from cost_static", "dsviz/products/curves.py",
  '''        cost = np.asarray(s[f"cost_{v}"][:, i, j], np.float32)''',
  '''        cost = np.asarray(s["cost_static"][:, i, j], np.float32)  # MUTATION''',
  ["tests/test_products.py::test_matching_curves_are_each_costs_own_softmax",
   "tests/test_rerun_log.py::test_recording_curves_are_each_volumes_matching_probability",
   "tests/test_viser_server_api.py::test_curve_panel_plots_each_volumes_matching_probability",
   "tests/test_gradio_demo.py::test_analyse_shows_the_products_of_the_right_fields"]),
 ("Gradio shows the static volume in the dynamic and fused slots", "dsviz/gradio/page.py",
  '''        out = {k: P.resize_nearest(v, (H, W)) for k, v in imgs.items()}''',
  '''        out = {k: P.resize_nearest(imgs["lowest_cost_depth_static"] if k.startswith("lowest_cost_depth") else v, (H, W))
               for k, v in imgs.items()}  # MUTATION''',
  ["tests/test_gradio_demo.py::test_analyse_shows_the_products_of_the_right_fields",
   "tests/test_gradio_demo.py::test_page_serves_the_products_of_the_right_fields"]),
 ("Viser draws the static lowest-cost depth in the dynamic layer", "dsviz/viser/clouds.py",
  '''    "lowest-cost dynamic": "lowest_cost_depth_dynamic",''',
  '''    "lowest-cost dynamic": "lowest_cost_depth_static",  # MUTATION''',
  ["tests/test_viser_server_api.py::test_layers_draw_the_products_of_their_own_field"]),
 ("Rerun swaps the occlusion masks", "dsviz/rerun/entities.py",
  '''            rec.log(f"{root}/occlusion_{v}", rr.SegmentationImage(s[f"occlusion_{v}"].astype(np.uint8)))''',
  '''            o = {"static": "dynamic", "dynamic": "static"}[v]  # MUTATION
            rec.log(f"{root}/occlusion_{v}", rr.SegmentationImage(s[f"occlusion_{o}"].astype(np.uint8)))''',
  ["tests/test_rerun_log.py::test_recording_values_are_the_products_of_the_right_fields"]),
 ("Viser colour modes swap the occlusion masks", "dsviz/viser/clouds.py",
  '''        return products.overlay(rgb, d[f"occlusion_{mode.split()[1]}"], products.OCCLUSION_COLOR)''',
  '''        return products.overlay(rgb, d[f"occlusion_{ {'static': 'dynamic', 'dynamic': 'static'}[mode.split()[1]] }"], products.OCCLUSION_COLOR)  # MUTATION''',
  ["tests/test_viser_server_api.py::test_colour_modes_paint_the_products_of_their_own_field"]),
 ("products (Gradio's images) swap the occlusion masks", "dsviz/products/maps.py",
  '''            out[f"occlusion_{v}"] = overlay(frame, s[f"occlusion_{v}"], palette.OCCLUSION_COLOR)''',
  '''            out[f"occlusion_{v}"] = overlay(frame, s[f"occlusion_{'dynamic' if v == 'static' else 'static'}"], palette.OCCLUSION_COLOR)  # MUTATION''',
  ["tests/test_products.py::test_masks_are_tinted_on_the_frame",
   "tests/test_gradio_demo.py::test_analyse_shows_the_products_of_the_right_fields"]),
 ("Rerun logs the rigid flow image as the residual flow", "dsviz/rerun/entities.py",
  '''        rec.log(f"{p}/flows/{name}", _jpeg(imgs[name], jpeg_quality))''',
  '''        rec.log(f"{p}/flows/{name}", _jpeg(imgs["rigid_flow"], jpeg_quality))  # MUTATION''',
  ["tests/test_rerun_log.py::test_recording_values_are_the_products_of_the_right_fields"]),
 ("Rerun logs cost_fused as fused_activation", "dsviz/rerun/entities.py",
  '''rr.Tensor(s["fused_activation"].astype(np.float16),''',
  '''rr.Tensor(s["cost_fused"].astype(np.float16),  # MUTATION
                                                                 ''',
  ["tests/test_rerun_log.py::test_recording_values_are_the_products_of_the_right_fields"]),
 ("the chart labels the dynamic curve as the complementary one", "dsviz/products/chart.py",
  '''    out = [{"key": v, "kind": "curve", "label": palette.VOLUME_LABELS[v],''',
  '''    out = [{"key": v, "kind": "curve", "label": palette.VOLUME_LABELS[{"dynamic": "fused", "fused": "dynamic"}.get(v, v)],  # MUTATION''',
  ["tests/test_viser_server_api.py::test_curve_panel_plots_each_volumes_matching_probability",
   "tests/test_gradio_demo.py::test_analyse_shows_the_products_of_the_right_fields"]),
 ("the matching curve of the fused volume from fused_activation", "dsviz/products/curves.py",
  '''        cost = np.asarray(s[f"cost_{v}"][:, i, j], np.float32)''',
  '''        cost = np.asarray(s["fused_activation" if v == "fused" and "fused_activation" in s else f"cost_{v}"][:, i, j], np.float32)  # MUTATION''',
  ["tests/test_products.py::test_matching_curves_are_each_costs_own_softmax",
   "tests/test_rerun_log.py::test_recording_curves_are_each_volumes_matching_probability"]),
 # issue 13: the oracle volume and the diagnostic numbers
 ("the oracle's matching curve from cost_static", "dsviz/products/curves.py",
  '''        cost = np.asarray(s[f"cost_{v}"][:, i, j], np.float32)''',
  '''        cost = np.asarray(s["cost_static" if v == "oracle" else f"cost_{v}"][:, i, j], np.float32)  # MUTATION''',
  ["tests/test_products.py::test_oracle_is_a_fourth_volume_only_with_the_true_pose",
   "tests/test_rerun_log.py::test_recording_curves_are_each_volumes_matching_probability",
   "tests/test_viser_server_api.py::test_curve_panel_plots_each_volumes_matching_probability",
   "tests/test_gradio_demo.py::test_analyse_shows_the_products_of_the_right_fields"]),
 ("Rerun logs the static lowest-cost depth as the oracle's", "dsviz/rerun/entities.py",
  '''rr.DepthImage(s[f"lowest_cost_depth_{v}"].astype(np.float32), meter=1.0,''',
  '''rr.DepthImage(s["lowest_cost_depth_static" if v == "oracle" else f"lowest_cost_depth_{v}"].astype(np.float32), meter=1.0,  # MUTATION
                                                               ''',
  ["tests/test_rerun_log.py::test_recording_values_are_the_products_of_the_right_fields"]),
 ("the numbers' table shows within2 in the top-1 rows", "dsviz/products/metrics.py",
  '''      for m, label in (("top1", "top-1"),''',
  '''      for m, label in (("within2", "top-1"),  # MUTATION
                       ''',
  ["tests/test_products.py::test_metrics_of_each_sample_are_diagnostic_metrics_of_that_sample",
   "tests/test_viser_server_api.py::test_metrics_panel_shows_each_frames_diagnostic_numbers",
   "tests/test_gradio_demo.py::test_page_serves_the_products_of_the_right_fields"]),
 ("Viser's numbers panel shows sample 0's numbers for every sample", "dsviz/viser/server.py",
  '''            self.metrics_panel.show(e.metrics[s] if e.metrics else None, e.no_metrics)''',
  '''            self.metrics_panel.show(e.metrics[0] if e.metrics else None, e.no_metrics)  # MUTATION''',
  ["tests/test_viser_server_api.py::test_metrics_panel_shows_each_frames_diagnostic_numbers"]),
 ("Rerun logs the validation's diag/ numbers outside the val/diag tree", "dsviz/rerun/observer.py",
  '''            self._put(("scalars", step, epoch, "val", dict(metrics)), heavy=False)''',
  '''            self._put(("scalars", step, epoch, "val", {k.replace("diag/", ""): v for k, v in metrics.items()}), heavy=False)  # MUTATION''',
  ["tests/test_rerun_log.py::test_validation_logs_every_diagnostic_number_under_one_tree"]),
 # issue 19 item 4: tests that passed on broken code, each now checking a value
 ("dsviz eval evaluates an eager, channels-first model", "dsviz/commands/eval.py",
  '''    prepare_inference(model)  # compiled''',
  '''    _ = lambda: prepare_inference(model)  # MUTATION (the call's text stays, as the old grep wanted)  # compiled''',
  ["tests/test_fast.py::test_eval_command_hands_the_evaluator_a_compiled_channels_last_model"]),
 ("the page silently loses its Rerun recording", "dsviz/gradio/page.py",
  '''        self.log_rerun = log_prediction if with_rerun else None''',
  '''        self.log_rerun = None  # MUTATION''',
  ["tests/test_gradio_demo.py::test_example_pair_every_output_and_click"]),
 ("the page launches without its upload limit", "dsviz/gradio/page.py",
  '''max_file_size=io.MAX_UPLOAD''',
  '''max_file_size=None''',
  ["tests/test_gradio_demo.py::test_bad_inputs_answer_and_server_keeps_serving"]),
 ("KITTI frames shrink by nearest neighbour, not by area", "dsdepth/data/kitti.py",
  '''    interp = cv2.INTER_AREA if width < img.shape[1] else cv2.INTER_LINEAR''',
  '''    interp = cv2.INTER_NEAREST if width < img.shape[1] else cv2.INTER_LINEAR  # MUTATION''',
  ["tests/test_kitti.py::test_resize_right_camera_and_fixed_fallback"]),
 ("RUN_DIR/best follows the last validation, not the best", "dsdepth/training/trainer.py",
  '''            e["bad"] += 1''',
  '''            e["bad"] += 1
            save_weights_folder(self.model, self.run_dir / "best", self.cfg)  # MUTATION''',
  ["tests/test_train.py::test_early_stop_at_convergence_keeps_the_best"]),
 ("cost_volume_grad is ignored with the post-matching skip", "dsdepth/model/networks/matching_encoder.py",
  '''grad = self.cost_volume_grad and torch.is_grad_enabled()''',
  '''grad = self.cost_volume_grad and torch.is_grad_enabled() and self.decoder_skip == "prematching"  # MUTATION''',
  ["tests/test_fidelity.py::test_decoder_skip_and_cost_volume_grad"]),
 ("the paper's APM averages the two SSIMs instead of keeping the better", "dsdepth/training/losses.py",
  '''S = (1 - torch.maximum(s_st, s_dy)).clamp(0, 2)''',
  '''S = (1 - (s_st + s_dy) / 2).clamp(0, 2)  # MUTATION''',
  ["tests/test_fidelity.py::test_apm_forms"]),
 ("a grayscale frame gets an empty blue channel", "dsdepth/predictor.py",
  '''a = np.repeat(a[..., None], 3, 2)''',
  '''a = np.stack([a, a, np.zeros_like(a)], 2)  # MUTATION''',
  ["tests/test_predictor.py::test_grayscale_and_rgba_accepted"]),
 ("RGBA drops the red channel instead of the alpha", "dsdepth/predictor.py",
  '''a = a[..., :3]''',
  '''a = a[..., 1:]  # MUTATION''',
  ["tests/test_predictor.py::test_grayscale_and_rgba_accepted"]),
 ("the diagnostic numbers score the final depth unscaled", "dsdepth/evaluation/diagnostic_metrics.py",
  '''r4 = ratio.view(-1, 1, 1, 1)''',
  '''r4 = torch.ones_like(ratio).view(-1, 1, 1, 1)  # MUTATION''',
  ["tests/test_diagnostic_metrics.py::test_real_tiny_model_forward"]),
 ("CV_com takes the min where only the static volume is occluded (Eq. 7 wants CV_D)", "dsdepth/model/cost_volume.py",
  '''choice[occ_s & ~occ_d] = 1''',
  '''choice[occ_s & ~occ_d] = 2  # MUTATION''',
  ["tests/test_model.py::test_diagnostics_fields_shapes_dtypes"]),
 ("the tiny preset's pose decoder grows", "dsdepth/config.py",
  '''dec_widths=(8, 16, 32, 64, 128), pose_dec_width=64,''',
  '''dec_widths=(8, 16, 32, 64, 128), pose_dec_width=96,  # MUTATION
                          ''',
  ["tests/test_model.py::test_tiny_preset_is_small"]),
 ("--set of an optional text field (data.path=...) is silently dropped", "dsdepth/config.py",
  '''        if t.lower() in ("none", "null", ""):''',
  '''        if t.lower() in ("none", "null", "") or args == (str, type(None)):  # MUTATION''',
  ["tests/test_config.py::test_every_field_can_be_set_from_its_own_text"]),
 ("a weights folder's pose encoder is never loaded (random weights stay)", "dsdepth/checkpoint.py",
  '''        mod.load_state_dict(sd, strict=True)''',
  '''        if part != "pose_encoder":  # MUTATION
            mod.load_state_dict(sd, strict=True)''',
  ["tests/test_checkpoint.py::test_official_manifest_folder_loads_strictly"]),
 ("infer --fast skips the warm-up", "dsviz/commands/infer.py",
  '''active = warm_up(predictor.model)''',
  '''active = False if args.fast else warm_up(predictor.model)  # MUTATION''',
  ["tests/test_cli.py::test_infer_fast_is_the_default_warm_up"]),
]
only = set(sys.argv[1:])
for n, (name, path, a, b, tests) in enumerate(M):
    if only and str(n) not in only:
        continue
    full = os.path.join(ROOT, path)
    src = open(full).read()
    assert src.count(a) == 1, (name, src.count(a))
    line = src[:src.index(a)].count("\n") + 1
    open(full, "w").write(src.replace(a, b))
    try:
        for t in tests:
            r = subprocess.run([sys.executable, "-m", "pytest", t, "-x", "-p", "no:cacheprovider", "-o", "addopts=--timeout=900"],
                               cwd=ROOT, capture_output=True, text=True, env=dict(os.environ, OMP_NUM_THREADS="1"))
            last = next((l for l in r.stdout.splitlines() if l.startswith("FAILED") or l.startswith("ERROR")), r.stdout.strip().splitlines()[-1])[:200]
            print(f"{n}\t{name}\t{path}:{line}\t{t}\t{'FAILS' if r.returncode else 'PASSES'}\t{last}", flush=True)
    finally:
        open(full, "w").write(src)
subprocess.run(["git", "status", "--short"], cwd=ROOT)
