# a local tag
name: !foo bar
