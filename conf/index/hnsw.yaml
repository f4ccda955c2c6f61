# HNSW graph (FAISS), exact re-ranking of the shortlist from the memory-mapped full vectors.
# Memory a place: ~8 hnsw_m bytes of graph + the stored vector (flat: 4 D, sq8: D, pq: pq_m bytes).
# Measured at 10^6 places: experiments/results/bench_scale.md. Keys: bevpr.inference.index.IndexSpec.
kind: hnsw
hnsw_m: 16                # graph degree
ef_construction: 40       # beam width while building
ef_search: 64             # beam width per query (recall vs latency)
hnsw_storage: flat        # flat | sq8 | pq (pq for 10^6 places in ~300 MB)
pq_m: null                # bytes per PQ code (hnsw_storage=pq; null: ~stored_dim / 4)
pq_nbits: 8
rerank: 64                # shortlist re-ranked by exact L2 (>= top_k)
train_size: 100000        # vectors sampled to train PQ / SQ
threads: null
