# python -m bevpr.localize checkpoint=<run>/checkpoints/best.ckpt map.session=db query.session=query [query.region=test]
# Builds a map of a database session with a trained model (or loads map.path when it holds one built by the same
# model), localizes every frame of a query session in it, and writes localize.csv (per query: top-k database frame
# ids, descriptor distances, top-1 map position, heading, and errors against the query's ground-truth pose) and
# localize_summary.json into the run folder; prints the median position / heading errors and the share within 2 m.
checkpoint: ???            # a training checkpoint (.ckpt) or a training run folder (uses checkpoints/best.ckpt)
device: cpu                # cpu | cuda | cuda:0 ...

map:
  root: null               # dataset root (prepared place dataset); null: the checkpoint's data config (+ data.* below)
  session: ???             # database session, e.g. db
  region: null             # train | val | test | buffer; null: every frame of the session
  path: null               # folder to save the built map to (map.npz + map.json), or to load it from when present
  rebuild: false           # ignore a map already at map.path
  polar: auto              # polar BEVs for the yaw step: store (float16) | recompute (top-1 only) | auto (store if <= 1 GiB)
query:
  root: null               # null: map.root
  session: ???             # query session, e.g. query
  region: null             # e.g. test (never select models on it)

data: {}                   # merged into the checkpoint's data config when map.root is null (e.g. data.root=/elsewhere)
top_k: 5
success_radius: 2.0        # metres: share of queries whose top-1 lies within it
batch_size: 16
num_workers: 0

output_dir: ${hydra:runtime.output_dir}

hydra:
  run:
    dir: outputs/localize/${now:%Y-%m-%d_%H-%M-%S}
  job:
    name: localize            # pinned: the log file is localize.log however bevpr is started
    chdir: false
