"""One module per `dsviz` sub-command: `add_arguments(parser)` and `run(args) -> int`."""
