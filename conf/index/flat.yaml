# Exact search (FAISS IndexFlatL2): every descriptor in memory (4 D bytes a place; 576 B for the packed
# 144-d DFT descriptor). Right for maps up to ~10^5 places. Keys: bevpr.inference.index.IndexSpec.
kind: flat
rerank: 64                # shortlist re-ranked by exact L2 from the memory-mapped vectors (>= top_k)
threads: null             # FAISS threads (null: FAISS's default)
