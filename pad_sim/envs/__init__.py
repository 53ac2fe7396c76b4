"""PAD-v0 environment: scenarios, bridge to highway-env, observation, labels, events, logs."""
