# Inverted file of k-means cells (HNSW over the centroids) holding product-quantized codes: the least
# memory (pq_m bytes + 8 B of id a place); exact re-ranking of the shortlist from the memory-mapped full
# vectors. Measured at 10^6 places: experiments/results/bench_scale.md. Keys: bevpr.inference.index.IndexSpec.
kind: ivf_pq
nlist: null               # cells (null: ~2 sqrt(N), a power of two: 2048 at 10^6)
nprobe: 16                # cells visited per query (recall vs latency)
pq_m: null                # bytes per code (null: ~stored_dim / 4: 36 for the packed DFT descriptor)
pq_nbits: 8
rerank: 64                # shortlist re-ranked by exact L2 (>= top_k)
train_size: 100000        # vectors sampled to train k-means and PQ
threads: null
