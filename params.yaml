# Default profile: runs end to end on a 2-core CPU without a GPU.
# Every key is required and checked (korol/config.py); `--set section.key=value` overrides one.
base:
  seed: 0
  tasks: [door, tool, relocation, reorientation, toy-relocation, pickup, insertion]
  # variants of `methods` below that dvc.yaml trains and evaluates on every task (open loop)
  methods: [kodex, korol, bc-gt, bc-image, ndp-gt, mean-plan, nearest-demo]
  # also evaluated re-planning (evaluate_closed_loop); none by default: the paper and the
  # reference run every method open loop (docs/params.md has what re-planning cost and gave)
  closed_loop: []
  # multi-task variants (one model on several tasks' stores: train_multi), evaluated on each of
  # multi_tasks with that task's controller
  multi_task: [korol-multi, kodex-multi]
  multi_tasks: &multi_tasks [door, tool, relocation, reorientation]
  device: cpu            # cpu | cuda | auto

generate_demos:
  num_demos: 50          # the paper's larger Kinova count; KODex on insertion: 48% at 20, 98% at 50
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
  cases: 50
  first_seed: 100000
  workers: 2
  controller_state: predicted   # predicted (KOROL's reference) | measured (KODex's)
  replan_every: 0        # 0: open loop (the reference); k: closed loop, re-plan every k steps
  closed_loop_replan_every: 10   # the evaluate_closed_loop stage of dvc.yaml
  videos: 1              # rollout GIFs per draw (the first cases); each costs 2.5 s of CPU on insertion
  distributions: [paper, env]   # each gets its own results (metrics/<task>/<method>.json)
  probe_ridge: 1.0e-3    # linear probe: object feature -> ground-truth object state
  horizon: null          # steps per case; null: the task's own (e.g. longer for imported demos)

export_cam:
  episode: 0
  frames: 6

# Method variants: each names its method (korol/methods/<module>.py registers it) and that
# method's own typed settings; editing one re-runs only that variant's stages. `module:` names a
# module of your own to import first; `closed_loop_replan_every` overrides the evaluate one.
methods:
  kodex:
    method: kodex
    ridge: 1.0e-3          # K = A pinv(G + ridge I); the reference: 0
  # The default KOROL departs from the reference where that was measured to matter on this
  # budget (docs/training.md); korol-reference and profiles/paper.yaml set the reference's values
  # back: lr 1e-4, ridge 0, first_frame_fraction 0, loss_weights none, channels rgbd+dct.
  # korol-average is that recipe with ResNet-18's global average pool before the head; `korol`
  # below is it with the keypoint encoder (docs/training.md, "Encoders that keep where things are").
  korol-average: &korol_average
    method: korol
    encoder: &encoder      # shared by the image methods (korol/methods/__init__.py EncoderSettings)
      feature_size: 8
      backbone: resnet18
      channels: rgbd       # rgbd | rgbd+dct (the paper's; here no better: door 76 -> 88%, insertion 58 -> 62% without)
      stages: 4            # 3: stop at the 256-channel stage, as the reference's CAM network does
      head: mlp            # mlp: pooled -> 128 -> ReLU -> feature | linear: one layer (an exact CAM)
      norm: batch          # batch: BatchNorm, as the reference | group: GroupNorm, the same in train and eval
      precision: float32   # float32 | bfloat16 (bf16 autocast + channels-last on the trunk; see training.md)
    horizon: 40
    batch_size: 8
    epochs: 40             # of iterations_per_epoch batches (docs/params.md: 40 against 60)
    sampling: windows      # an epoch: iterations_per_epoch batches over all windows | demos: the reference's
    iterations_per_epoch: 20
    passes: 1              # sampling demos only: passes over the demos per epoch, one window each
    refit_every: 20        # M of Algorithm 1; 0: fit K once before training only
    refit_offset: 0        # refit after c epochs when (c - offset) % M == 0; the reference: 1
    first_frame_fraction: 0.5   # windows per batch starting at t0 = 0, where execution plans from
    lr: 1.0e-3             # the paper's 1e-4 barely moves f_theta in 600 steps
    lr_schedule: linear    # linear: to lr * lr_final_fraction | step: lr * lr_decay ** (epoch // lr_decay_every)
    lr_final_fraction: 0.1
    lr_decay: 0.9          # step only
    lr_decay_every: 10     # step only
    optimiser_per_epoch: false   # re-create Adam every epoch, as the reference does
    ridge: 1.0e-3          # K = A pinv(G + ridge I), for KOROL and KODex alike; the reference: 0
    loss: sum              # sum over steps and dims, mean over windows | reference: its 0.05 * sum of L1 means
    loss_weights: std      # none: the reference's L1 | std: each robot-state dim over its std (insertion 34% -> 58%)
    feature_loss_every: 0  # k > 0: also match K's object part to f_theta's feature every k steps (reference door: 10)
    validate_every: 5      # epochs between validations (held-out loss and plan error; the last epoch always);
                           # the curves only with select: last (1: door 0.5 s an epoch of 3.3, same weights)
    select: last           # last: the last epoch; best: the epoch with the lowest val_plan_rms
                           # (best chooses among the validated epochs: set validate_every 1 with it)
  # Image encoders that keep where things are (korol/models/encoder.py), one step at a time on
  # korol-average's recipe: ResNet-18 stopped after layer2 (an 8x8 map at 64 px), GroupNorm, and a
  # spatial soft-argmax of 16 keypoints in place of the average pool, each with its expected depth
  # (a 3-D point); then two coordinate channels beside RGB-D (CoordConv); then random-shift
  # augmentation (korol). Not in base.methods; docs/training.md has what each step measured.
  korol-keypoints: &korol_keypoints
    <<: *korol_average
    encoder:
      <<: *encoder
      stages: 2
      norm: group
      pool: keypoints
      keypoints: 16
      keypoint_depth: true
  korol-keypoints-coords:
    <<: *korol_keypoints
    encoder:
      <<: *encoder
      stages: 2
      norm: group
      pool: keypoints
      keypoints: 16
      keypoint_depth: true
      coords: true
  # The default KOROL: korol-keypoints-coords trained with random-shift augmentation (each frame
  # padded by 4 px and cropped back at a random offset; evaluation sees the frame as it is);
  # docs/training.md, "Encoders that keep where things are", has what it measured against
  # korol-average and KODex.
  korol: &korol
    <<: *korol_keypoints
    encoder:
      <<: *encoder
      stages: 2
      norm: group
      pool: keypoints
      keypoints: 16
      keypoint_depth: true
      coords: true
      shift: 4
  # the paper's ablation "no refit of K" (M = infinity): KOROL's settings, K fitted once before
  # training. Not in base.methods (a run costs what korol's does): korol-stage train --task door
  # --method korol-no-refit, or add it there.
  korol-no-refit:
    <<: *korol
    refit_every: 0
  # The paper's multi-tasking K_multi (korol/methods/korol_multi.py): one encoder and one K on
  # the four ADROIT tasks' stores together, robot states padded to their 30 joints; trained by
  # korol-stage train-multi, evaluated per task with the task's controller. KOROL's settings at
  # four times the iterations, so that each task's demos get the windows a single-task run gets.
  korol-multi: &korol_multi
    <<: *korol_average     # the average-pool encoder its rows were measured with
    method: korol-multi
    tasks: *multi_tasks
    iterations_per_epoch: 80   # four tasks' demos: four times a single-task run's batches (docs/params.md)
  # the reference's multi-task KODex (korol/methods/kodex_multi.py): one K on the four tasks'
  # ground-truth object states, each projected by a fixed random linear map to 8 dims
  kodex-multi:
    method: kodex-multi
    ridge: 1.0e-3
    tasks: *multi_tasks
    object_size: 8
    projection_seed: 100
  korol-multi-34:          # the paper's ResNet-34 and ResNet-50 rows (not in base.multi_task here)
    <<: *korol_multi
    encoder:
      <<: *encoder
      backbone: resnet34
  korol-multi-50:
    <<: *korol_multi
    encoder:
      <<: *encoder
      backbone: resnet50
  # KOROL as the reference code trains it (hychen-naza/KOROL Korol/<Task>_optimal_feature_training.py;
  # korol/methods/korol/schedule.py): an epoch is one window per demo (25 steps of 8 at 200 demos),
  # lr 1e-4 x0.9 every 10 epochs with Adam re-created every epoch, K fitted before training and
  # refitted after epochs 51, 101, ... by A pinv(G) (scipy.linalg.pinv's cutoff, as the reference;
  # docs/training.md, "The pseudo-inverse's cutoff"), the L1 loss summed, the last epoch kept.
  # Not in base.methods of the default profile (profiles/paper-10.yaml runs it).
  korol-reference: &korol_reference
    <<: *korol_average
    encoder:
      <<: *encoder
      channels: rgbd       # tool, relocation, pen; door: rgbd+dct (per_task)
    epochs: 201
    sampling: demos
    passes: 1
    refit_every: 50
    refit_offset: 1
    first_frame_fraction: 0
    lr: 1.0e-4
    lr_schedule: step
    lr_decay: 0.9
    lr_decay_every: 10
    optimiser_per_epoch: true
    ridge: 0
    loss: reference
    loss_weights: none
    validate_every: 10     # the reference validates never; here its curves every 10 epochs
    select: last
    per_task:              # where the reference's scripts differ by task
      door: {feature_loss_every: 10, encoder: {channels: rgbd+dct}}   # 5 frames per window, each encoded alone
      tool: {epochs: 251}
      relocation: {epochs: 501}
      reorientation: {epochs: 16, passes: 10, lr_decay_every: 1, refit_every: 5}
  # KOROL-reference for its CAM figure: RGB-D only on every task, as the paper takes its CAMs
  # (its Limitations: the DCT channels have no spatial layout to map), and ResNet-18 stopped at
  # the 256-channel stage with a linear head, as the reference's CAM network (resnet_vis.py):
  # an exact CAM on an 8x8 map at 128 px (2x2 with the full network at 64 px). Door, 10 demos,
  # seed 0 (docs/training.md, "Where the CAM falls"). Profile paper-10-128 runs it.
  korol-reference-cam:
    <<: *korol_reference
    encoder:
      <<: *encoder
      channels: rgbd
      stages: 3
      head: linear
    per_task:
      door: {feature_loss_every: 10}
      tool: {epochs: 251}
      relocation: {epochs: 501}
      reorientation: {epochs: 16, passes: 10, lr_decay_every: 1, refit_every: 5}
  # the reference's multi-task script (Korol/Multitask_optimal_feature_training.py): its schedule
  # on the four tasks' demos together (an epoch: one window per demo of all tasks), 2001 epochs,
  # K refitted every 50, ResNet-18 on RGB-D; -34 and -50 are the paper's deeper rows. The paper
  # profile runs them (a GPU's work: 2001 x 800 windows at 256 px).
  korol-multi-reference: &korol_multi_reference
    <<: *korol_reference
    method: korol-multi
    tasks: *multi_tasks
    encoder:
      <<: *encoder
      channels: rgbd
    epochs: 2001
    feature_loss_every: 0
    validate_every: 50
    per_task: {}
  korol-multi-reference-34:
    <<: *korol_multi_reference
    encoder:
      <<: *encoder
      channels: rgbd
      backbone: resnet34
  korol-multi-reference-50:
    <<: *korol_multi_reference
    encoder:
      <<: *encoder
      channels: rgbd
      backbone: resnet50
  # Behavior Cloning as the KOROL reference runs it (../shared/notes/baselines.md, "BC")
  bc-gt:
    method: bc
    observation: gt
    encoder: null
    hidden: [64, 128, 64]
    lr: 1.0e-4
    lr_decay: 0.9
    lr_decay_every: 50     # epochs
    batch_size: 8
    epochs: 1001           # the reference's door and tool; one random transition per demo each
    validate_every: 50
  bc-image:
    method: bc
    observation: image
    encoder: *encoder
    hidden: [64, 128, 64]
    lr: 1.0e-4
    lr_decay: 0.9
    lr_decay_every: 50
    batch_size: 8
    epochs: 80             # CPU scale, 400 steps (the reference: 1001; docs/params.md: 80 against 240 and 40)
    validate_every: 40
    closed_loop_replan_every: 1   # closed loop re-encodes every step, as an image policy runs
  # Neural Dynamic Policies as the KOROL reference runs them (korol/methods/ndp.py); ndp-image at
  # the reference's epochs, not in base.methods (no CPU scale yet). An epoch is one pass over the
  # training demos: 1000 epochs are 7,000 steps at 50 demos (profile paper-10's scale: docs/params.md).
  ndp-gt: &ndp
    method: ndp
    observation: gt
    encoder: null
    basis: 30              # Gaussian basis functions per state dimension
    a_z: 25.0              # b_z = a_z / 4
    dt: 0.01
    hidden: [128, 256, 128]
    output_scale: 1000.0   # the network's output x this, as the reference
    horizon: null          # trajectory points fitted: null, the whole demo
    lr: 1.0e-3
    lr_decay: 0.9
    lr_decay_every: 50     # epochs (the reference's door; tool 20, relocation and pen 100)
    batch_size: 8
    epochs: 1000
    validate_every: 50
  ndp-image:
    <<: *ndp
    observation: image
    encoder: *encoder
    horizon: 70            # the first 70 robot states, from the first frame's feature
    lr_decay_every: 100
    epochs: 3001           # the reference's door
    validate_every: 100
  # Diffusion Policy as the KOROL reference runs it (korol/methods/diffusion.py), at a CPU scale;
  # profiles/paper.yaml sets the reference's back (U-Net 256/512/1024, GT 1000 epochs at batch
  # 256, image 500 epochs at batch 8). Not in base.methods (about 25 min a task at 2,000 steps on
  # the 2-core CPU); profile paper-10 runs it. docs/params.md has what this scale measured.
  dp-gt: &dp
    method: diffusion-policy
    observation: gt
    encoder: null
    obs_horizon: 2
    pred_horizon: 16
    action_horizon: 8
    down_dims: [128, 256, 512]  # the reference: [256, 512, 1024]; [64, 128, 256] at 3,000 steps: door 0% (chunks further off than standing still)
    kernel: 5
    groups: 8
    step_dim: 128          # the reference: 256
    train_steps: 100
    lr: 3.0e-4             # the reference: 1e-4 (loss after 200 steps: 0.42 against 0.64; 1e-3 does not train)
    weight_decay: 1.0e-6
    warmup_steps: 300      # the reference: 500
    batch_size: 256
    epochs: 200            # the reference: 1000; about 2,000 steps at 40 training demos (paper-10: 667)
    ema_warmup: false      # diffusers' default decay, as the reference's call gives
    validate_every: 100
    controller_state: measured   # the reference: DP's controller sees the measured hand state
    agent:                 # evaluate time: changing these re-evaluates without retraining
      sampler: ddpm        # the reference's DDPM, with 10 steps instead of 100 (paper-10 seed 0, tool: 38/40 against 40/40, 12x faster);
      inference_steps: 10  # DDIM 10 (the earlier choice): tool 25.5% against 95.0%, door 29.0 / 89.0% against 47.0 / 84.5% (docs/methods.md)
  dp-image:
    <<: *dp
    observation: image
    encoder:
      <<: *encoder
      channels: rgbd+dct   # the reference's: RGB-D + DCT, GroupNorm, a 512-d feature
      norm: group
      feature_size: 512
    batch_size: 8
    epochs: 20             # the reference: 500; too few for its results (docs/params.md)
    validate_every: 5
  mean-plan:
    method: mean-plan      # trivial references, evaluated on the same cases
  nearest-demo:
    method: nearest-demo
