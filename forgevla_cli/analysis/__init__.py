"""Looking inside trained models: feature-collapse diagnostics of the policy's latents."""
