"""The inference effect of each fidelity switch (docs/FIDELITY.md), on the parity weights and inputs.

    python benchmarks/fidelity_effects.py

Builds the seeded parity folder (tests/parity_weights.py), runs the Predictor with the authors'
switches (what an official folder loads with; equal to the authors' code to float noise, see
tests/test_parity_authors.py), then flips one switch at a time and prints how much the final depth
(max relative change per pixel) and the static / dynamic volumes (max absolute change) move.
"""
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from dsdepth.checkpoint import load_state_into  # noqa: E402
from dsdepth.model.model import DSDepth  # noqa: E402
from dsdepth.predictor import Predictor  # noqa: E402
from tests.parity_weights import write_parity_folder  # noqa: E402

SWITCHES = [("decoder_skip", "postmatching"), ("flow_scale", 0.2), ("flow_input", "authors_train"),
            ("flow_volume_source", "quarter"), ("cost_ssim_term", "paper"), ("cost_l1_term", "own"),
            ("cost_edge_mask", "own"), ("fusion_form", "paper")]


def main():
    torch.set_num_threads(1)
    g = np.load(Path(__file__).resolve().parents[1] / "tests" / "data" / "parity_authors_eval.npz")
    with tempfile.TemporaryDirectory() as tmp:
        folder = write_parity_folder(Path(tmp) / "w")
        base = Predictor.from_pretrained(folder)
        ref = base.predict(g["prev"], g["cur"], K=g["K"])
        print("| switch (authors -> other) | depth max rel | static volume max abs | dynamic volume max abs |")
        print("|---|---|---|---|")
        for field, value in SWITCHES:
            m = DSDepth(replace(base.model.cfg, **{field: value}))
            load_state_into(m, folder)
            p = Predictor(m.eval(), base.config).predict(g["prev"], g["cur"], K=g["K"])
            dz = np.abs(p.depth - ref.depth) / ref.depth
            ds = (p.diagnostics.cost_static - ref.diagnostics.cost_static).abs().max().item()
            dd = (p.diagnostics.cost_dynamic - ref.diagnostics.cost_dynamic).abs().max().item()
            print(f"| {field} = {value} | {dz.max():.1e} | {ds:.1e} | {dd:.1e} |")


if __name__ == "__main__":
    main()
