# Boustrophedon coverage: each robot sweeps its strip of the unit square in `lanes` lanes.
kind: lawnmower
speed: 0.02
radius: null
lanes: 4
weights: unit
