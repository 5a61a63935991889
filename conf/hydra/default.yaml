# Run and sweep folders (git-ignored). Each job writes metrics.json, result.npz, field.png
# beside Hydra's .hydra/ and its log; `torchfield-collect multirun/<date>/<time>` gathers them.
run:
  dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
sweep:
  dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
  subdir: ${hydra.job.num}
job:
  chdir: false
  name: torchfield       # the log file is torchfield.log
