"""The command layer beside the CLI and the experiments: tools over a finished run (bench, visualize)."""
