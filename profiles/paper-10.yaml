description: >-
  Table 1's 10-demo column on a CPU: the four ADROIT tasks, KOROL on the reference code's schedule
  (methods.korol-reference) at 64x64, the default's CPU recipe (methods.korol, the keypoint encoder) and that recipe with
  the average-pool encoder (methods.korol-average) beside it, that recipe with K learned end to end
  (methods.korol-k-learned: from the least-squares fit, refitted as Algorithm 1 does; korol-k-identity:
  from the identity, never refitted; docs/disturbance.md), KODex,
  BC, NDP and Diffusion Policy with ground truth and on images (at their CPU scales) and the
  trivial references on the same 200 unseen cases of each case distribution, 5 training seeds.
seeds: [0, 1, 2, 3, 4]
params:
  base:
    tasks: [door, tool, relocation, reorientation]
    methods: [kodex, korol-reference, korol, korol-average, korol-k-learned, korol-k-identity, bc-gt, bc-image, ndp-gt,
              ndp-image, dp-gt, dp-image, mean-plan, nearest-demo]
    closed_loop: []
    multi_task: []
    multi_tasks: []
  generate_demos:
    num_demos: 12          # build_dataset.val_fraction 0.2 keeps 2 for validation: 10 training demos
  evaluate:
    cases: 200
  methods:
    bc-image:
      epochs: 200          # the default's 400 steps (2 batches an epoch here; the reference: 1001 epochs)
    ndp-gt:                # NDP's CPU scale at 10 demos (docs/methods.md has what each setting bought)
      epochs: 3000         # 6,000 steps at 10 demos (the reference's 1000 epochs: 2,000 here, 25,000 at 200)
      basis: 60            # the reference: 30
    dp-gt:
      epochs: 667          # 2,001 steps on door at 10 demos (3 batches an epoch; tool 2: 1,334), what was measured (params.yaml, dp-gt)
    ndp-image:
      epochs: 1000         # 2,000 steps, 10-13 min a task; seed 0: 4.5 / 6.0, 0, 0 / 0, 0%. The reference's 3001 on door: 9.5 / 22.5%, 20 min
