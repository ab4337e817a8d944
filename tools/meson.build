# tools/: the btf command line
