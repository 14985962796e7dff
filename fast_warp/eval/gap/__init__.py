"""The sim2sim gap table (``python -m fast_warp.eval.gap``; the CLI is ``__main__``: it runs the eval CLI)."""
