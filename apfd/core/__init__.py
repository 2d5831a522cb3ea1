"""The pure core: values in, values out. No clock, socket, file or environment variable."""
