"""``python -m bevpr`` points at the entry points."""

print("bevpr: use python -m bevpr.train | bevpr.evaluate | bevpr.prepare (see README.md)")
