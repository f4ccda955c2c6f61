# The paper: lr / 10 after 20 of 30 epochs, i.e. at 2/3 of the run.
_target_: bevpr.training.schedulers.MultiStepFraction
max_epochs: ${trainer.max_epochs}
fractions: [0.667]
gamma: 0.1
interval: epoch
