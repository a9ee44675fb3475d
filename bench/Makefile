# Builds the ViSP baseline of `spherevs bench` where Debian's libvisp-dev is installed.
CXX ?= g++
visp_step: visp_step.cpp
	$(CXX) -O2 -std=c++17 -o $@ $< $$(pkg-config --cflags --libs visp)
