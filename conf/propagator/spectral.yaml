# exp(-L t) by the 'spectral' propagator (torchfield.propagators).
name: spectral
