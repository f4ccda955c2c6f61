"""Data layer: on-disk place-dataset format, sources (synthetic, NCLT, Oxford), batching."""
