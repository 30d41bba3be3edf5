"""Views: the meshcat scene with the alarm dashboard, and report plots."""
