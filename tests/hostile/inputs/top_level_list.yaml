# a list where a mapping is expected
- name: x
- name: y
