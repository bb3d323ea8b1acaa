"""The neural controller: the vectorized Keras ensemble, its numpy forward pass, the τ-model, the MLflow wrapper."""
