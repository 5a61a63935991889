# exp(-L t) by the 'expm' propagator (torchfield.propagators).
name: expm
