# an anchor whose value contains its own alias
name: &loop [1, *loop]
