"""The jobs the command line, the desktop program and the demos share: typed options in, a result
out, a trace for progress."""
