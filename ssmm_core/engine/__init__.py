"""The engine: spatial algebra, the model, dynamics, contact, integration, equilibrium."""
