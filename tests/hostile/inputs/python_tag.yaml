# a Python object tag (an unsafe loader would run this)
name: !!python/object/apply:os.system ["touch pwned"]
