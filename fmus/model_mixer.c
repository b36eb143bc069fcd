/*
 * Blender of N_STREAMS (3) liquid streams into a mixing tank: the project's FMU with ARRAY INPUTS
 * (FMI 3.0 arrays F and T of 3 elements; FMI 2.0 scalars F[1]..F[3], T[1]..T[3]). Time in minutes.
 *
 *   F_out  = sum_i F_i                               (m3/min)
 *   T_mix  = sum_i F_i T_i / F_out                   (degC; = Tm when F_out = 0)
 *   dTm/dt = (sum_i F_i T_i - F_out Tm) / V          (degC/min)
 *   T_out  = Tm
 *
 * Steady state: Tm = T_mix; gains dT_out/dF_i = (T_i - T_mix) / F_out, dT_out/dT_i = F_i / F_out,
 * dF_out/dF_i = 1, dF_out/dT_i = 0. Directional derivatives: analytic (states, inputs and V).
 */
#include "fmu_core.h"

#define VAL(name) (m->r[VR_##name])
#define SEED(name) (seed ? seed[VR_##name] : 0.0)

Status model_eval(Instance *m, const double *seed, double *tg) {
    const double *F = &m->r[VR_F], *T = &m->r[VR_T];
    const double V = VAL(V), Tm = VAL(Tm);
    double Fs = 0.0, S = 0.0;
    int i;
    for (i = 0; i < N_STREAMS; i++) {
        Fs += F[i];
        S += F[i] * T[i];
    }
    {
        const double f = (S - Fs * Tm) / V;
        VAL(der_Tm) = f;
        VAL(F_out) = Fs;
        VAL(T_mix) = Fs > 0.0 ? S / Fs : Tm;
        VAL(T_out) = Tm;
        if (seed != NULL) {
            double dFs = 0.0, dS = 0.0;
            const double dTm = SEED(Tm), dV = SEED(V);
            for (i = 0; i < N_STREAMS; i++) {
                const double dF = seed[VR_F + i], dT = seed[VR_T + i];
                dFs += dF;
                dS += dF * T[i] + F[i] * dT;
            }
            tg[VR_der_Tm] = (dS - dFs * Tm - Fs * dTm) / V - f * dV / V;
            tg[VR_F_out] = dFs;
            tg[VR_T_mix] = Fs > 0.0 ? dS / Fs - S * dFs / (Fs * Fs) : dTm;
            tg[VR_T_out] = dTm;
        }
    }
    return ST_OK;
}
