"""Diagnostics -> everything a viewer shows, computed once. Rerun, Viser and Gradio only render
what these functions return, so the three show the same thing the same way.

    s = sample_of(diag, i)                  # per-sample slicing (sample.py)
    matched_samples(outputs, B)             # the samples matching augmentation left alone (sample.py)
    images(s)                               # every 2-D product by Diagnostics name (maps.py)
    point_cloud(depth, K, colors)           # back-projection, clouds, PLY (clouds.py)
    matching_curves(s, x, y), probe_pixels(s)   # from costs only (curves.py)
    curve_figure(c), chart_series(c)        # the one matching-curve chart (chart.py)
    volumes_of(s)                           # static, dynamic, fused [, oracle where the data had the true pose]
    sample_metrics(diag, i), metrics_markdown(m)   # diagnostic_metrics of one sample, its table (metrics.py)
    palette: colours, labels, units (palette.py)
"""
from .chart import chart_series, curve_figure, figure_series, y_max
from .clouds import backproject, intrinsics_at, pixel_point, point_cloud, read_ply, write_ply
from .curves import TEMPERATURE, cell_of, marks, matching_curves, probabilities, probe_pixels
from .maps import (abs_rel_colors, abs_rel_error, bins_range, colorize_depth, colorize_scalar, colormap,
                   consistency_colors, depth_range, error_range, flow_colors, fusion_choice_colors, images, overlay,
                   resize_nearest, rgb_u8, depth_ranges)
from .metrics import (MAIN_ROWS, VALIDATION_VIEWS, metrics_caption, metrics_markdown, metrics_table,
                      missing_ground_truth, sample_metrics)
from .palette import *  # noqa: F401,F403 -- the palette's names are part of the products' vocabulary
from .sample import Sample, head, matched_samples, sample_of, samples_of, to_numpy, volumes_of
