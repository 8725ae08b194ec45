# an overflowing float
name: x
value: 1e999
