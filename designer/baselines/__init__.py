"""The methods the paper compares P1 with, one module each (see each module's docstring):
Lin et al. 2016 (`lin`), Zhao 2018 (`zhao`), Yang et al. 2018 (`yang`), Xiao et al. 2022
(`xiao`), and the graph structures the given-graph methods use (`structures`)."""
