# exp(-L t) by the 'auto' propagator (torchfield.propagators).
name: auto
