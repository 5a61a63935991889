# exp(-L t) by the 'eigh' propagator (torchfield.propagators).
name: eigh
