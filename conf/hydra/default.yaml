# Run and sweep folders (git-ignored). Each job writes run.json, metrics.json, result.npz and
# field.png beside Hydra's .hydra/ and its log; `torchfield-collect multirun/<date>/<time>`
# gathers a sweep. Default folder names end in microseconds, the process id and random
# digits: two runs started in the same second never share a folder.
defaults:
  - override help: torchfield
run:
  dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}-${tf_uid:}
sweep:
  dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}-${tf_uid:}
  subdir: ${hydra.job.num}
job:
  chdir: false
  name: torchfield       # the log file is torchfield.log
callbacks:
  # Ends a sweep with one summary line (finished, skipped, failed); exit status 1 if a job failed.
  torchfield_sweep:
    _target_: torchfield.app.main.SweepSummary
