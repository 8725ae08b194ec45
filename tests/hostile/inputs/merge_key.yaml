# a merge key
base: &base {a: 1}
name:
  <<: *base
