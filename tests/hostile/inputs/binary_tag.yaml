# a binary scalar
name: !!binary aGVsbG8=
