"""Task simulator (demonstrations), fault scenarios, consequence model and campaigns."""
