"""Retrieval evaluation: Recall@N (pure functions), FAISS index, yaw error, Lightning callbacks."""
