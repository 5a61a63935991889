# `python -m torchfield --help`: what the app does, its groups, common overrides, sweeps.
# $APP_CONFIG_GROUPS and $CONFIG are filled in by Hydra from the configs actually composed
# (with any overrides on the command line, e.g. `--help network=chain`).
app_name: torchfield
header: |
  torchfield: scalar field estimation by a networked robot swarm.

  N robots on a network (chain, grid, ring, torus or random geometric graph) measure a field
  at t = 0 (a Gaussian bump, or Atlantic salinity), then average with their neighbours,
  dX/dt = -L X. Only k accessible robots are read, at `rate` Hz for `T` s. Each job
  reconstructs every robot's initial value from that series (Tikhonov-regularised least
  squares, weight `lam`), and writes metrics.json, result.npz and field.png into its run
  folder (mode=observability: the observability figures instead).
footer: |
  == Common overrides ==
    python -m torchfield network=chain                    # the paper's chain
    python -m torchfield network.n=400 sensors.ratio=0.1  # 20 x 20 grid, 40 sensors
    python -m torchfield sensors=count sensors.count=12   # k given directly
    python -m torchfield solver=direct lam=1e-3           # the exact minimiser
    python -m torchfield noise=gaussian lam=gcv solver=auto posterior=true   # lam from the data, std
    python -m torchfield sensors=placed sensors.criterion=aopt                # sensors by design
    python -m torchfield noise=gaussian noise.sigma=0.05 seed=4
    python -m torchfield field=salinity                   # Atlantic salinity at 25 m (consensus prior)
    python -m torchfield experiment=paper_chain           # a named run (conf/experiment/)
    python -m torchfield --cfg job                        # print the composed config

  == Sweeps ==
    python -m torchfield -m network=chain,grid sensors.ratio=0.1,0.3 network.n=100,400
    python -m torchfield -m ... hydra/launcher=joblib hydra.launcher.n_jobs=2   # parallel
    python -m torchfield -m ... hydra.sweep.dir=D resume=true   # rerun only unfinished jobs
    torchfield-collect D                                  # one table of the sweep's jobs

  == Documentation ==
    docs/app.md (this app), docs/SPEC.md (the mathematics), README.md (the library).
    --hydra-help shows Hydra's own options; --cfg job the config; --info the search path.
template: |
  ${hydra.help.header}
  == Config groups (group=option) ==
    network      the communication graph: chain, grid (default), ring, torus, random_geometric
    field        the true field: gaussian (default), salinity (shipped boxes or a NetCDF file)
    sensors      the accessible robots: first (default, ratio 0.3), count, random, placed (by a criterion)
    solver       the reconstruction: auto (default: the fastest exact route), direct, cg, lbfgs, adam
    propagator   how exp(-L t) is applied: auto (default), spectral, eigh, expm, chebyshev, rk4
    noise        measurement noise: none (default), gaussian
    experiment   named runs and sweeps of the paper (paper_grid, paper_chain, paper_sweep, ...)

  Options found in the config search path:

  $APP_CONFIG_GROUPS

  == Keys of this configuration (override any with key=value) ==

  $CONFIG
  ${hydra.help.footer}
