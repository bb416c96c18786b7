# cramp evaluation: `python -m cramp.evaluate [key=value ...]` (docs/evaluation.md).
# Every key can be overridden on the command line, Hydra style: suite=large limit=5
# planner=[lacam,greedy] render=2 out=eval/quick
suite: table1            # table1 | large | ablation | movingai | random | pogema_random
planner: policy          # one of policy, lacam, odrmstar, pibt, pibt_swap, stay, random, greedy, or a list
checkpoint: null         # planner=policy: a checkpoint file or a run folder (its latest.pt);
                         # null: the policy shipped in the package (cramp-default.pt)
limit: null              # the first N instances of every set (quick look)
workers: 1               # processes for the centralised planners
time_limit: 10.0         # seconds per instance for lacam / odrmstar
max_steps: null          # null: the suite's protocol cap (256 on 20x20, see docs)
collision_system: null   # null: the suite's protocol (priority; soft for pogema_random)
device: cpu
render: 0                # GIF + SVG of the first K instances of every set
seed: 0                  # the random baseline's seed; policy's sampling, pibt's tie-breaks
decode: sample           # planner=policy: sample (softmax(logits/temperature)) | greedy (argmax)
temperature: 1.0         # decode=sample only; > 0
mask: valid              # planner=policy: valid (PRIMAL's mask) | walls (obstacles only) | none
shield: none             # planner=policy: none (the pure policy) | pibt (CS-PIBT shield) | pibt_swap (with PIBT's swap)
guidance: 0.0            # planner=policy: >= 0; ranks moves toward the goal first by this much (0: the policy alone)
progress: true           # tqdm bars and one line per set
out: eval/${suite}/${now:%Y-%m-%d_%H-%M-%S}

movingai:                # suite=movingai
  folder: null           # a folder of .scen files and their .map files
  agents: [8, 16, 32, 64]
random:                  # suite=random
  size: 20
  densities: [0.0, 0.1, 0.2, 0.3]
  agents: [8, 16, 32, 64]
  count: 100
  seed: 0
pogema_random:           # suite=pogema_random
  agents: null           # null: all of 8, 16, 24, 32, 48, 64

hydra:
  job:
    chdir: false
  run:
    dir: ${out}
