"""The method: the fully convolutional network, targets, losses, training and evaluation."""
