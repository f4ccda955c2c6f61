# No metric pose: the top-1 map frame's position and the polar-correlation heading (retrieval only).
enabled: false
rerank: false
bev_dims: 0
