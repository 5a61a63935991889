# Atlantic salinity (psu) at `depth` m in a shipped box (torchfield.ocean.salinity_boxes()),
# or from a NetCDF file: field.path=... field.variable=s_an field.bbox=[lat_min,lat_max,lon_min,lon_max].
# land: what a robot over land reads -- nearest (the nearest ocean cell) or error.
kind: salinity
box: natl_subtropical
depth: 25.0
path: null
variable: s_an
bbox: null
land: error
