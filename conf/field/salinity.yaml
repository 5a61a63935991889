# @package _global_
# Atlantic salinity (psu) at `depth` m in a shipped box (torchfield.ocean.salinity_boxes()),
# or from a NetCDF file: field.path=... field.variable=s_an field.bbox=[lat_min,lat_max,lon_min,lon_max]
# (field.depth=null for a variable without a depth axis, field.time_index=<i> for a file
# with a time axis). land: what a robot over land reads -- nearest (the nearest ocean cell)
# or error.
field:
  kind: salinity
  box: natl_subtropical
  depth: 25.0
  path: null
  variable: s_an
  bbox: null
  time_index: null
  land: error
# The field sits near 35 psu, far from the paper's zero prior: a lam rule (lam=gcv) or a
# large lam would pull the estimate towards 0. The consensus prior (the accessible robots'
# mean at t = T) centres it; `prior=zero` on the command line still wins.
prior: consensus
