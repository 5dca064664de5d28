"""The deployable missile control fin of the paper's section IV: substructure
meshes (Fig. 7), coupling through the nonlinear hinge (Fig. 15), the linear
cases of Tables 3–4 and the time simulation of the reduced nonlinear model."""
