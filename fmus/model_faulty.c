/*
 * A small FMU that misbehaves on purpose, for the reliability / fault-isolation tests. It mirrors
 * the Python model tests/faulty_models.py::Faulty with a first-order lag added so that it has a
 * state:  dx/dt = (2 u + d - x) / tau,  y = x  (steady-state gain dy/du = 2, dy/dd = 1).
 *
 * Whenever the model is evaluated (getDerivatives / getReal of y / doStep / directional
 * derivatives / exitInitializationMode) with the input u EXACTLY equal to
 *   crash_at (13): the process dies with a real segmentation fault (SIGSEGV; abort() as a fallback),
 *   hang_at  (17): the call never returns (busy infinite loop),
 *   error_at (19): the call returns fmi2Error / fmi3Error (with a logged message),
 *   nan_at   (23): the output y is NaN (status OK; the state stays finite).
 * The four values are fixed parameters. Directional derivatives: analytic.
 */
#include <math.h>
#include <stdlib.h>

#include "fmu_core.h"

#define R(name) (m->r[VR_##name])
#define SEED(name) (seed ? seed[VR_##name] : 0.0)

static volatile int *volatile null_pointer = NULL;
static volatile unsigned long spin = 0;

Status model_eval(Instance *m, const double *seed, double *tg) {
    const double u = R(u), d = R(d), tau = R(tau), x = R(x);
    const double f = (2.0 * u + d - x) / tau;

    if (u == R(crash_at)) {
        *null_pointer = 1; /* SIGSEGV */
        abort();
    }
    if (u == R(hang_at)) {
        for (;;) spin++;
    }
    if (u == R(error_at)) {
        core_log(m, ST_ERROR, "logStatusError", "faulty: input u = %g equals error_at: failing on purpose", u);
        return ST_ERROR;
    }
    R(der_x) = f;
    R(y) = (u == R(nan_at)) ? NAN : x;
    if (seed != NULL) {
        tg[VR_der_x] = (2.0 * SEED(u) + SEED(d) - SEED(x)) / tau - f * SEED(tau) / tau;
        tg[VR_y] = (u == R(nan_at)) ? NAN : SEED(x);
    }
    return ST_OK;
}
