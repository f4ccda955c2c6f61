# Deformable BEV (paper Sec. IV-C, Eqs. 3-4; BEVFormer spatial cross-attention): one learned query per
# BEV cell, num_anchors height anchors per query, deformable attention around each anchor's projection
# in the views that see it (per-view gathering of visible queries), residual + LayerNorm + FFN.
# Defaults suit the synthetic world (data=synthetic: +-32 m, z 0..8 m).
# Paper's NCLT setting: encoder.grid_size=100 encoder.num_anchors=20 encoder.num_points=1 with data=nclt
# (the authors' release: 100x100 queries, 20 anchors x 1 point, 4 heads, 6 layers of width 256).
_target_: bevpr.models.encoders.deformable_bev.DeformableBEVEncoder
in_channels: ${backbone.out_channels}
out_channels: ${model.bev_channels}
bev_range: ${data.bev_range}      # half side of the BEV square, metres
z_range: ${data.z_range}          # anchor heights (body frame), metres
grid_size: 32                     # X = Y cells, one query each
num_anchors: 4                    # height anchors per query (N_h)
num_heads: 4
num_points: 2                     # sampling points per head and anchor
num_layers: 2
ffn_channels: null                # null: 2 x out_channels
self_attention: false             # deformable self-attention over the BEV in every layer (costs ~ a cross-attention)
self_attention_points: 4
dropout: 0.0
rebatch: true                     # per-view gathering of visible queries (false: all queries x all views)
query_sharing: cell               # cell: one learned query per BEV cell (paper, BEVFormer); radius: one per ring of
                                  # cells at the same distance, so the BEV is yaw-equivariant (review finding 1)
offset_init: detr                 # detr: points start 1..P feature px from the anchor's projection (Deformable-DETR);
                                  # centred: 0..P-1, each head's first point at the projection (review finding 2)
