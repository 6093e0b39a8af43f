# Default profile: runs end to end on a 2-core CPU without a GPU.
# Every key is checked (korol/config.py; a method's settings in its module); `--set section.key=value`
# overrides one.
base:
  seed: 0
  tasks: [door, tool, relocation, reorientation, toy-relocation, pickup, insertion]
  # variants of `methods` below that dvc.yaml trains and evaluates on every task (open loop)
  methods: [kodex, korol, bc-gt, bc-image, ndp-gt, mean-plan, nearest-demo]
  # also evaluated re-planning (evaluate_closed_loop); none by default: the paper and the
  # reference run every method open loop (docs/params.md has what re-planning cost and gave)
  closed_loop: []
  # also evaluated under disturbance (evaluate_disturbed: open loop, every k steps, event-triggered,
  # beside the expert); none by default, profiles/disturbance.yaml runs kodex and korol
  disturbed: []
  # multi-task variants (one model on several tasks' stores: train_multi), evaluated on each of
  # multi_tasks with that task's controller; K_multi (korol-multi, 13 min of training here) runs in
  # profiles/multi.yaml, at 50 demos a task (docs/params.md, "base.multi_task")
  multi_task: [kodex-multi]
  multi_tasks: &multi_tasks [door, tool, relocation, reorientation]
  device: cpu            # cpu | cuda | auto

generate_demos:
  # 20 training demos (build_dataset.val_fraction keeps 5): the paper's 20-demo Kinova column, and
  # the hour on the 2-core CPU; 50 before (what the cut changed: docs/params.md, "num_demos";
  # profiles kinova-50 and multi run 50)
  num_demos: 25
  first_seed: 0
  max_attempts: 200      # demo seeds are first_seed .. first_seed + max_attempts - 1
  image_size: 64
  horizon: null          # null: each task's own (door 70, tool 50, relocation 100, reorientation 100)
  workers: 2
  expert_dir: null       # DAPG policies folder; null: $KOROL_DAPG_DIR
  distribution: paper    # env (the simulator's reset) | paper (the appendix's test ranges)

build_dataset:
  chunk_frames: 256
  depth_clip: 2.0        # metres
  val_fraction: 0.2

train_controller:
  epochs: 1000
  batch_size: 256
  lr: 1.0e-3
  patience: 50           # epochs without a better validation loss before stopping

evaluate:
  cases: 25              # per case distribution; the profiles' tables: 50 or 200 (docs/budgets.md)
  first_seed: 100000
  workers: 2
  controller_state: predicted   # predicted (KOROL's reference) | measured (KODex's)
  replan_every: 0        # 0: open loop (the reference); k: closed loop, re-plan every k steps
  closed_loop_replan_every: 10   # the evaluate_closed_loop stage of dvc.yaml
  videos: 1              # rollout GIFs per draw (the first cases); each costs 2.5 s of CPU on insertion
  video_frame_every: 2   # a GIF shows every 2nd state at 10 frames/s: half the renders (docs/params.md)
  distributions: [paper, env]   # each gets its own results (metrics/<task>/<method>.json)
  probe_ridge: 1.0e-3    # linear probe: object feature -> ground-truth object state
  # the probe reads every k-th frame of each episode, its first included (door, the average-pool
  # KOROL at 4 against 1: mean R^2 0.356 against 0.347 trained; docs/budgets.md)
  probe_frame_every: 4
  horizon: null          # steps per case; null: the task's own (e.g. longer for imported demos)
  perturb: false         # move each case's object or goal once, mid-episode (korol/tasks/disturbance.py)
  # event-triggered re-planning (evaluate-disturbed): re-plan when the one-step surprise passes
  # this quantile of its value over the training demos' frames (korol/rollout/trigger.py)
  trigger_quantile: 0.999
  # of what: executions, the planner's own undisturbed runs of the training demos' cases; demos,
  # the demos' frames (korol/evaluation/evaluate.py, calibrate_trigger)
  trigger_calibration: executions

export_cam:
  episode: 0
  frames: 6

# Method variants: each names its method (korol/methods/<module>.py registers it) and that
# method's own typed settings; editing one re-runs only that variant's stages. `module:` names a
# module of your own to import first; `closed_loop_replan_every` overrides the evaluate one.
methods:
  # Each entry lists only what differs from its method's defaults (korol/methods/<module>.py
  # says what each setting means); docs/methods.md describes every variant.
  kodex:
    method: kodex
  # KOROL's defaults: the CPU recipe with ResNet-18's average pool (docs/training.md)
  korol-average:
    method: korol
  # the default KOROL: the keypoint encoder (docs/training.md, "Encoders that keep where things are")
  korol:
    method: korol
    encoder: &keypoints
      stages: 2
      norm: group
      pool: keypoints
      keypoint_depth: true
      coords: true
      shift: 4
  # K learned end to end by the rollout loss (korol/methods/korol/__init__.py, k_update), not
  # refitted only: from the least-squares fit with Algorithm 1's refits, and from the identity
  # with none (as "Going with the Flow", arXiv 2602.07413, learns its operator)
  korol-k-learned:
    method: korol
    encoder: *keypoints
    k_update: gradient
  korol-k-identity:
    method: korol
    encoder: *keypoints
    k_update: gradient
    k_init: identity
    refit_every: 0
  korol-keypoints:
    method: korol
    encoder: {stages: 2, norm: group, pool: keypoints, keypoint_depth: true}
  korol-keypoints-coords:
    method: korol
    encoder: {stages: 2, norm: group, pool: keypoints, keypoint_depth: true, coords: true}
  # the paper's ablation "no refit of K" (M = infinity)
  korol-no-refit:
    method: korol
    encoder: *keypoints
    refit_every: 0
  # the paper's K_multi: one encoder and one K on the four ADROIT tasks (korol/methods/korol_multi.py)
  korol-multi:
    method: korol-multi
    tasks: *multi_tasks
    iterations_per_epoch: 80
    # the average-pool encoder: on the keypoint encoder it trained in 403 against 789 s here but lost
    # 28 to 40 points on door and tool (docs/params.md, "methods.korol-multi")
  korol-multi-34:          # the paper's ResNet-34 and ResNet-50 rows (not in base.multi_task here)
    method: korol-multi
    tasks: *multi_tasks
    iterations_per_epoch: 80
    encoder: {backbone: resnet34}
  korol-multi-50:
    method: korol-multi
    tasks: *multi_tasks
    iterations_per_epoch: 80
    encoder: {backbone: resnet50}
  # the reference's multi-task KODex (korol/methods/kodex_multi.py)
  kodex-multi:
    method: kodex-multi
    tasks: *multi_tasks
  # KOROL as the reference code trains it (korol/methods/korol/schedule.py; profile paper-10)
  korol-reference: &korol_reference
    method: korol
    epochs: 201
    sampling: demos
    refit_every: 50
    refit_offset: 1
    first_frame_fraction: 0
    lr: 1.0e-4
    lr_schedule: step
    optimiser_per_epoch: true
    ridge: 0
    loss: reference
    loss_weights: none
    validate_every: 10     # the reference validates never; here its curves every 10 epochs
    per_task:              # where the reference's scripts differ by task
      door: {feature_loss_every: 10, encoder: {channels: rgbd+dct}}   # 5 frames per window, each encoded alone
      tool: {epochs: 251}
      relocation: {epochs: 501}
      reorientation: {epochs: 16, passes: 10, lr_decay_every: 1, refit_every: 5}
  # korol-reference with the reference's CAM network (profile paper-10-128)
  korol-reference-cam:
    <<: *korol_reference
    encoder: {stages: 3, head: linear}
    per_task:
      door: {feature_loss_every: 10}
      tool: {epochs: 251}
      relocation: {epochs: 501}
      reorientation: {epochs: 16, passes: 10, lr_decay_every: 1, refit_every: 5}
  # the reference's multi-task schedule; -34 and -50: the paper's deeper rows (profile paper)
  korol-multi-reference: &korol_multi_reference
    <<: *korol_reference
    method: korol-multi
    tasks: *multi_tasks
    epochs: 2001
    validate_every: 50
    per_task: {}
  korol-multi-reference-34:
    <<: *korol_multi_reference
    encoder: {backbone: resnet34}
  korol-multi-reference-50:
    <<: *korol_multi_reference
    encoder: {backbone: resnet50}
  # Behavior Cloning as the reference runs it (../shared/notes/baselines.md, "BC")
  bc-gt:
    method: bc
  bc-image:
    method: bc
    observation: image
    encoder: {}            # the defaults' encoder, trained jointly
    epochs: 40             # CPU scale, 200 steps on 40 demos (the reference: 1001; 80 gave the same 0/50 on door and insertion, docs/params.md)
    validate_every: 40
    closed_loop_replan_every: 1   # closed loop re-encodes every step, as an image policy runs
  # Neural Dynamic Policies as the reference runs them (profile paper-10's scale: docs/params.md)
  ndp-gt:
    method: ndp
  ndp-image:
    method: ndp
    observation: image
    encoder: {}
    horizon: 70            # the first 70 robot states, from the first frame's feature
    lr_decay_every: 100
    epochs: 3001
    validate_every: 100
  # Diffusion Policy at a CPU scale (profile paper-10; the reference's scale: profiles/paper.yaml)
  dp-gt:
    method: diffusion-policy
    controller_state: measured   # the reference: DP's controller sees the measured hand state
    agent: &dp_agent       # evaluate time: changing these re-evaluates without retraining
      sampler: ddpm        # the reference's DDPM, with 10 steps instead of 100 (docs/methods.md)
      inference_steps: 10
  dp-image:
    method: diffusion-policy
    observation: image
    encoder: {channels: rgbd+dct, norm: group, feature_size: 512}   # the reference's image encoder
    batch_size: 8
    epochs: 20             # the reference: 500; too few for its results (docs/params.md)
    validate_every: 5
    controller_state: measured
    agent: *dp_agent
  mean-plan:
    method: mean-plan      # trivial references, evaluated on the same cases
  nearest-demo:
    method: nearest-demo
