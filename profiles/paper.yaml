description: >-
  The paper's scale, for a GPU machine: 256x256 RGB-D, 200 training demos (250 generated, 50 held
  out for validation), KOROL on the reference code's schedule, KODex, BC (ground truth and
  images, the reference's 1001 epochs) and the trivial references, the multi-task K_multi with
  ResNet-18, 34 and 50 on the reference's multi-task schedule, 200 unseen cases per case
  distribution, 5 training seeds.
seeds: [0, 1, 2, 3, 4]
params:
  base:
    tasks: [door, tool, relocation, reorientation]
    methods: [kodex, korol-reference, bc-gt, bc-image, mean-plan, nearest-demo]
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
