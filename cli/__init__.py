"""The ``tacex-dsrl`` command line: typed configs in, calls into the library out."""
