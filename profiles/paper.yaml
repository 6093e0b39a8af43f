description: >-
  The paper's scale, for a GPU machine: 256x256 RGB-D, 200 training demos (250 generated, 50 held
  out for validation), KOROL on the reference code's schedule, KODex, BC (ground truth and
  images, the reference's 1001 epochs), NDP and Diffusion Policy (ground truth and images, the
  reference's scale) and the trivial references, the multi-task K_multi with
  ResNet-18, 34 and 50 on the reference's multi-task schedule, 200 unseen cases per case
  distribution, 5 training seeds.
seeds: [0, 1, 2, 3, 4]
params:
  base:
    tasks: [door, tool, relocation, reorientation]
    methods: [kodex, korol-reference, bc-gt, bc-image, ndp-gt, ndp-image, dp-gt, dp-image, mean-plan, nearest-demo]
    closed_loop: [kodex, korol-reference, bc-image]
    multi_task: [korol-multi-reference, korol-multi-reference-34, korol-multi-reference-50]
    multi_tasks: [door, tool, relocation, reorientation]
    device: auto
  generate_demos:
    num_demos: 250
    max_attempts: 500
    image_size: 256
    workers: 8
  evaluate:
    cases: 200
    workers: 8
  methods:
    bc-image:
      epochs: 1001
    dp-gt: &dp_reference   # the reference's scale (params.yaml has the CPU one)
      down_dims: [256, 512, 1024]
      step_dim: 256
      lr: 1.0e-4
      warmup_steps: 500
      epochs: 1000
      agent: {sampler: ddpm, inference_steps: 100}
    dp-image:
      <<: *dp_reference
      epochs: 500
