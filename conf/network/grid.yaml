# l1 x l2 lattice, 4-neighbour. A square grid from n (a perfect square); otherwise give
# network.l1 (robots per row, l2 = n / l1) or network.l1 and network.l2 with network.n=null.
kind: grid
n: 100
l1: null
l2: null
