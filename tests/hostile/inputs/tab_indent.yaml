name:
	- x
