# The linear probes of the learned features: a part of the pipeline of ../../dvc.yaml in a file of its own, so that DVC, which
# rewrites the whole lock file of a stage's dvc.yaml after every stage, rewrites this small
# dvc.lock instead of the root's (docs/budgets.md). Its stages are named with the file:
# `dvc repro pipelines/probe/dvc.yaml:probe@door`; a plain `dvc repro` at the root runs them,
# as the root's stages depend on their outputs.
vars:
  - ../../params.yaml   # the root's params.yaml; every stage has wdir: ../.. (paths, params and commands from the root)
stages:
  probe:
    # linear probe: R^2 of the ground-truth object state from the feature of every variant
    # whose model has a learned image encoder (held-out episodes)
    foreach: ${base.tasks}
    do:
      wdir: ../..
      cmd: >-
        korol-stage probe --task ${item} --models models/${item}
        --dataset data/datasets/${item}.zarr --out metrics/${item}/probe.json
      deps:
        - stages/probe.py
        - stages/common.py
        - korol/evaluation/probe.py
        - korol/methods
        - korol/models/build.py
        - korol/models/encoder.py
        - korol/data/dct.py
        - models/${item}
        - data/datasets/${item}.zarr
      params:
        - base.methods
        - evaluate.probe_ridge
        - evaluate.probe_frame_every
      metrics:
        - metrics/${item}/probe.json:
            cache: false

  probe_multi:
    wdir: ../..
    # the same probe of each multi-task variant's shared encoder, per task of base.multi_tasks (a
    # variant without an image encoder writes an empty file)
    matrix:
      task: ${base.multi_tasks}
      method: ${base.multi_task}
    cmd: >-
      korol-stage probe --task ${item.task} --multi --method ${item.method} --models models/multi
      --dataset data/datasets/${item.task}.zarr --out metrics/${item.task}/probe_${item.method}.json
    deps:
      - stages/probe.py
      - stages/common.py
      - korol/evaluation/probe.py
      - korol/methods
      - korol/models/build.py
      - korol/models/encoder.py
      - korol/data/dct.py
      - models/multi/${item.method}.pt
      - data/datasets/${item.task}.zarr
    params:
      - evaluate.probe_ridge
      - evaluate.probe_frame_every
    metrics:
      - metrics/${item.task}/probe_${item.method}.json:
          cache: false
