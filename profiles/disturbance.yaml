description: >-
  Not in the paper: the default profile's models of door, relocation, toy-relocation and
  insertion (its demos, stores, controllers, KODex and KOROL with the default encoder) evaluated
  under disturbance. On the first of evaluate.distributions each case's object or goal is moved
  once (korol/tasks/disturbance.py); KODex and KOROL run open loop, re-planning every
  closed_loop_replan_every (10) steps and event-triggered (korol/rollout/trigger.py), each with and
  without the move, beside the task expert under the same move. The report's "Under disturbance"
  table. On the 2-core CPU the eight evaluate-disturbed stages took about 28 min beside another
  job, on top of the default's stages of these tasks (docs/disturbance.md).
seeds: [0]
params:
  base:
    tasks: [door, relocation, toy-relocation, insertion]
    methods: [kodex, korol]
    closed_loop: []
    disturbed: [kodex, korol]
    multi_task: []
    multi_tasks: []
