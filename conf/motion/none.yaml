# The robots stay where they are: the network's links hold for the whole observation.
kind: none
