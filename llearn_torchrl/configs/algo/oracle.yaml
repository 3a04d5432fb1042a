# The same controller on the plant's true model: the physical limit of this structure at 48 Hz.
name: oracle
