# The first `count` robots.
kind: first
ratio: null
count: 30
