description: >-
  The paper's real-robot table (20 cases a task on a Kinova arm), its 50-demo column, in our
  simulated robosuite tasks: 50 training demos (63 generated, 13 held out), KOROL at the
  default's CPU recipe (64x64), NDP with ground truth at its CPU scale, and the trivial
  references on the same 50 unseen cases of each case distribution (the default profile's
  Kinova rows train on 40). The paper's NDP and Diffusion Policy rows stand beside our
  ground-truth variants. Diffusion Policy is not in the run: dp-gt at its CPU scale is 3,000-3,400
  steps a task here (50 demos x 74-84 windows, batches of 256, 200 epochs), 90-100 min at the
  1.75 s a step kinova-20's training took (one thread beside another job, the AMD EPYC); add
  dp-gt to base.methods to run it.
seeds: [0]
params:
  base:
    tasks: [toy-relocation, pickup, insertion]
    methods: [korol, ndp-gt, mean-plan, nearest-demo]
    closed_loop: []
    multi_task: []
    multi_tasks: []
  generate_demos:
    num_demos: 63          # build_dataset.val_fraction 0.2 keeps 13 for validation: 50 training demos
