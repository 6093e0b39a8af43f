description: >-
  The paper's real-robot table (20 cases a task on a Kinova arm), its 20-demo column, in
  our simulated robosuite tasks: 20 training demos (25 generated, 5 held out), KOROL at the
  default's CPU recipe (64x64), NDP with ground truth at its CPU scale, and the trivial
  references on the same 50 unseen cases of each case distribution. The paper's NDP and Diffusion
  Policy rows stand beside our ground-truth variants (the paper's robot baselines are trained as
  in its simulation). Diffusion Policy is not in the run: dp-gt at its CPU scale is about 1,400
  steps of 1.9 s here (20 demos x 80 steps in windows of 256, 200 epochs), about 45 min a task.
seeds: [0]
params:
  base:
    tasks: [toy-relocation, pickup, insertion]
    methods: [korol, ndp-gt, mean-plan, nearest-demo]
    closed_loop: []
    multi_task: []
    multi_tasks: []
  generate_demos:
    num_demos: 25          # build_dataset.val_fraction 0.2 keeps 5 for validation: 20 training demos
