# a NaN
name: x
value: .nan
