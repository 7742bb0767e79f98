"""Studies of the dissertation reproduced on the stack.

The passivity cases of 7.1 and the return test of 7.2.  Each returns plain results and tables; the
command line prints them and ``reports`` draws them.
"""
