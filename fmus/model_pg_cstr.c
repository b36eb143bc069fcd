/*
 * Propylene-glycol CSTR (docs/models.md section 1; METHODS.md section 9 case 4).
 * Time in minutes; rates per hour in the parameters are divided by 60.
 * Directional derivatives: analytic (hand-written forward mode of the equations below).
 */
#include <math.h>

#include "fmu_core.h"

#define K0 3.294e26   /* m3/(kmol h) */
#define EA 155600.0   /* kJ/kmol */
#define RG 8.314      /* kJ/(kmol K) */
#define DH (-90000.0) /* kJ/kmol */
#define Q0 2.556      /* m3/h */
#define CP 3558.0     /* kJ/(m3 K) */

#define R(name) (m->r[VR_##name])
#define SEED(name) (seed ? seed[VR_##name] : 0.0)

Status model_eval(Instance *m, const double *seed, double *tg) {
    const double qw = R(qw), F = R(F_PO), T0 = R(T0), V = R(V), C = R(C), T = R(T);
    const double q = Q0 + qw;
    const double Tk = T + 273.2;
    const double k = K0 * exp(-EA / (RG * Tk));
    const double rate = k * C * C;

    R(der_C) = (F / V - C * q / V - rate) / 60.0;
    R(der_T) = (rate * (-DH) / CP - q * (T - T0) / V) / 60.0;
    R(T_out) = T;
    R(C_out) = C;
    R(conversion) = 1.0 - C * q / F;

    if (seed != NULL) {
        const double dqw = SEED(qw), dF = SEED(F_PO), dT0 = SEED(T0), dV = SEED(V), dC = SEED(C), dT = SEED(T);
        const double dk = k * EA / (RG * Tk * Tk) * dT;
        const double drate = dk * C * C + 2.0 * k * C * dC;
        tg[VR_der_C] = (dF / V - F * dV / (V * V) - (dC * q + C * dqw) / V + C * q * dV / (V * V) - drate) / 60.0;
        tg[VR_der_T] = (drate * (-DH) / CP - (dqw * (T - T0) + q * (dT - dT0)) / V + q * (T - T0) * dV / (V * V)) / 60.0;
        tg[VR_T_out] = dT;
        tg[VR_C_out] = dC;
        tg[VR_conversion] = -(dC * q + C * dqw) / F + C * q * dF / (F * F);
    }
    return ST_OK;
}
