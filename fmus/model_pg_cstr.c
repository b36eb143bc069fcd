/*
 * Propylene-glycol CSTR (docs/models.md section 1; METHODS.md section 9 case 4).
 * Time in minutes; rates per hour in the parameters are divided by 60.
 *
 *   dC/dt = [F_PO/V - C (q0 + qw)/V - k(T) C^2] / 60
 *   dT/dt = [k(T) C^2 (-dH) V - (q0 + qw)(T - T0) cP] / (V cP) / 60
 *   k(T)  = k0 exp(-E / (R (T + 273.2)))
 *   q_out = (q0 + qw) / 60   (outflow, m3/min)
 *
 * Directional derivatives: analytic (hand-written forward mode with respect to the states, the
 * inputs and all parameters V, k0, E, R, dH, q0, cP).
 */
#include <math.h>

#include "fmu_core.h"

#define VAL(name) (m->r[VR_##name])
#define SEED(name) (seed ? seed[VR_##name] : 0.0)

Status model_eval(Instance *m, const double *seed, double *tg) {
    const double qw = VAL(qw), F = VAL(F_PO), T0 = VAL(T0), C = VAL(C), T = VAL(T);
    const double V = VAL(V), k0 = VAL(k0), E = VAL(E), Rg = VAL(R), mdH = -VAL(dH), q0 = VAL(q0), cP = VAL(cP);
    const double q = q0 + qw;
    const double Tk = T + 273.2;
    const double e = exp(-E / (Rg * Tk));
    const double k = k0 * e;
    const double rate = k * C * C;

    VAL(der_C) = (F / V - C * q / V - rate) / 60.0;
    VAL(der_T) = (rate * mdH / cP - q * (T - T0) / V) / 60.0;
    VAL(T_out) = T;
    VAL(C_out) = C;
    VAL(conversion) = 1.0 - C * q / F;
    VAL(q_out) = q / 60.0;

    if (seed != NULL) {
        const double dqw = SEED(qw), dF = SEED(F_PO), dT0 = SEED(T0), dC = SEED(C), dT = SEED(T);
        const double dV = SEED(V), dk0 = SEED(k0), dE = SEED(E), dRg = SEED(R), dmdH = -SEED(dH);
        const double dq = SEED(q0) + dqw, dcP = SEED(cP);
        /* dk = exp(-E/(R Tk)) dk0 + k (-dE/(R Tk) + E dR/(R^2 Tk) + E dT/(R Tk^2)) */
        const double dk = e * dk0 + k * (-dE / (Rg * Tk) + E * dRg / (Rg * Rg * Tk) + E * dT / (Rg * Tk * Tk));
        const double drate = dk * C * C + 2.0 * k * C * dC;
        tg[VR_der_C] = (dF / V - F * dV / (V * V) - (dC * q + C * dq) / V + C * q * dV / (V * V) - drate) / 60.0;
        tg[VR_der_T] = (drate * mdH / cP + rate * dmdH / cP - rate * mdH * dcP / (cP * cP)
                        - (dq * (T - T0) + q * (dT - dT0)) / V + q * (T - T0) * dV / (V * V)) / 60.0;
        tg[VR_T_out] = dT;
        tg[VR_C_out] = dC;
        tg[VR_conversion] = -(dC * q + C * dq) / F + C * q * dF / (F * F);
        tg[VR_q_out] = dq / 60.0;
    }
    return ST_OK;
}
