"""Small helpers every hil subpackage may use, and nothing else above it: child-process
command lines and lifetimes, the JSON sanitiser, service logging, the progress bar, output
paths with atomic writes, and the fixed safety limits. Imports no other hil subpackage.
"""
