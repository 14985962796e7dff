"""File suffixes the exporters write, in one place: the exporters and the CLIs that check ``--export_*``
paths before a long rollout read them from here (and import no exporter, no usd-core, no renderer)."""

USD_SUFFIXES = (".usd", ".usda", ".usdc")  # binary or text by suffix, as usd-core decides (case matters)
VIDEO_SUFFIXES = (".gif", ".mp4")  # compared lower-cased
