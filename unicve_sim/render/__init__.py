"""Off-screen video, HUD overlays, plots and the meshcat bridge."""
