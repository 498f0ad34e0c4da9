"""Evaluation: depth metrics (crops, caps, median scaling), the paper's protocols, and the
diagnostic metrics that score each volume against ground truth per region."""
