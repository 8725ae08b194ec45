# a list as a mapping key
name: x
? [a, b]
: 1
