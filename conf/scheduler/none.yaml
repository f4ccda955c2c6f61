# Constant learning rate.
_target_: null
