"""Training: the Trainer (one process or DDP), the losses, optimiser and schedule, resumable
sampling, run folders and validation."""
