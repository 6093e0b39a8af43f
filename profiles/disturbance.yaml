description: >-
  Not in the paper: the default profile's models (at 50 demos) of door, relocation, toy-relocation and
  insertion (its demos, stores, controllers, KODex and KOROL with the default encoder) evaluated
  under disturbance. On the first of evaluate.distributions each case's object or goal is moved
  once (korol/tasks/disturbance.py); KODex and KOROL run open loop, re-planning every
  closed_loop_replan_every (10) steps and event-triggered (korol/rollout/trigger.py), each with and
  without the move, beside the task expert under the same move. The report's "Under disturbance"
  table. On the 2-core CPU, at low priority beside other jobs, `dvc exp run` of the eight
  evaluate_disturbed stages took 106 min from a fresh clone (the four tasks' demos, stores,
  controllers, KODex, KOROL and expert runs first), 37 of them the eight stages (docs/disturbance.md;
  their results: reports/disturbance/).
seeds: [0]
params:
  base:
    tasks: [door, relocation, toy-relocation, insertion]
    methods: [kodex, korol]
    closed_loop: []
    disturbed: [kodex, korol]
    multi_task: []
    multi_tasks: []
  generate_demos:
    num_demos: 50       # 40 training demos, as its results were made (the default has 25 since)
  evaluate:
    cases: 50           # the default evaluates 25
