# Random waypoint from the network's positions; links while robots are within `radius`
# (null: the network's longest link at t = 0). Speed in unit-square units per second.
kind: random_waypoint
speed: 0.01
radius: null
pause: 0.0
weights: unit
