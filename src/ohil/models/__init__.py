"""Neural networks: the phase predictor, the DAML policy and the LSTM meta-learner."""
