"""Fitting scene parameters to images.

- `spec`: what a fit is given (`Free`, `Target`, `Stage`, `Noise`, `FitSpec`);
- `config`: the fit config's keys and `load_fit_config`;
- `targets`: target images, read or rendered, and their checks;
- `layout`: the free parameters in the params and in one flat vector;
- `bijections`: the maps between bounded physical values and the solver's space;
- `residuals`: each stage's residual (pixels, cumulative sums, blur);
- `steps`: optimistix solvers one compiled step at a time;
- `solve`: `fit`, the loop that runs the stages (`run_stage`);
- `uncertainty`: the Gauss-Newton standard errors;
- `starts`: a fit from several starts, spread over the devices;
- `result`, `report`: `FitResult`, `result.json` and `fit.png`.
"""
