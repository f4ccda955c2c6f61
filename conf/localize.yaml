# python -m bevpr.localize checkpoint=<run>/checkpoints/best.ckpt map.session=db query.session=query [query.region=test]
# Builds a map of a database session with a trained model (or loads map.path when it holds one built by the same
# model), localizes every frame of a query session in it (retrieval, then metric pose from the BEV), and writes
# into the run folder: localize.csv and localize.json (per query: pose, confidence, top-k with distances and
# correlation peaks, errors against the ground truth where there is one, timings per stage), localize_summary.json,
# trajectory.png and, with a calibrated confidence, precision_recall.csv.
defaults:
  - pose: bev               # bev: metric x, y, yaw from the BEV | none: map frame position + polar heading
  - sequence: none          # none | hmm (temporal filter over consecutive query frames)
  - index: flat             # flat (exact) | hnsw | ivf_pq: how the map is searched (approximate ones for 10^5..10^6 places)
  - _self_

checkpoint: ???            # a training checkpoint (.ckpt) or a training run folder (uses checkpoints/best.ckpt)
device: cpu                # cpu | cuda | cuda:0 ...

map:
  root: null               # dataset root (prepared place dataset); null: the checkpoint's data config (+ data.* below)
  session: ???             # database session, e.g. db
  region: null             # train | val | test | buffer; null: every frame of the session
  path: null               # folder to save the built map to (map.json + index + places), or to load it from when present
  rebuild: false           # ignore a map already at map.path
  stream: false            # true: write the map to map.path batch by batch while it is built (bounded memory: large maps)
  polar: auto              # polar BEVs for the retrieval-only heading: store | recompute | auto (pose=bev: recompute)
query:
  root: null               # null: map.root
  session: ???             # query session, e.g. query
  region: null             # e.g. test (never select models on it)

confidence:
  path: null               # a fitted confidence model (confidence.json) to use; null: calibrate one when below is set
  calibrate_region: null   # e.g. val: fit the confidence on this region of query.session (never on test)
  max_heading_deg: 5.0     # success = within success_radius and this heading error (labels of the calibration)
  precision_levels: [0.9, 0.95, 0.99]

data: {}                   # merged into the checkpoint's data config when map.root is null (e.g. data.root=/elsewhere)
top_k: 5
success_radius: 2.0        # metres
batch_size: 16
num_workers: 0
plot: true                 # trajectory.png

output_dir: ${hydra:runtime.output_dir}

hydra:
  run:
    dir: outputs/localize/${now:%Y-%m-%d_%H-%M-%S}
  job:
    name: localize            # pinned: the log file is localize.log however bevpr is started
    chdir: false
