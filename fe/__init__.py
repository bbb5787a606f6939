"""Material model, synthetic flow-stress surfaces, fixed profiles and the implicit FE solver."""
