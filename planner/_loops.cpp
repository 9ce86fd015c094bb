// Loops of the planner compiled, each bit for bit what its Python reference gives:
//
// * run: the servo loop of planner.timing (reference: ServoSimulator.step), below;
// * stepping: Gpredict's target rule (reference: baselines._stepping_index_py);
// * sweep: the reachable-lag sweep of planner.fastplan (reference: fastplan._sweep_py);
// * segment: the controller steps of planner.timing.segment_setpoints, each one Ruckig's offline
//   trajectory from one setpoint state to the next (reference: timing._segment_steps_py).
//
// run is Ruckig's online update (Ruckig::update written out over its calculate and at_time, on
// the library the ruckig wheel ships: include/ and lib64/libruckig.a), one controller per group
// of axes, stepped toward a table of targets with the target rules of ServoSimulator._rules, the
// same arithmetic in the same order (compiled without contraction into fused multiply-adds), so
// the motion is, bit for bit, what ServoSimulator.step gives row by row (tests/test_plan.py,
// tests/test_sweep.py).
//
// run(tq, tv, lo, hi, vmax, amax, jmax, q0, v0, a0, starts, rows, cycle_s, span_s,
//     out_q, out_v, out_a, out_fastest, peaks)
//   tq (N, n) target angles, tv (N, n) target rates or None; lo, hi the soft travel (deg),
//   vmax, amax, jmax, q0, v0, a0 (n,); starts (G + 1,) int64 column ranges of the groups (one
//   controller each), rows (G,) int64 rows each group runs (row 0 is its start state);
//   out_q (N, n) and out_v, out_a (N, n) or None are filled on each group's rows, out_fastest
//   (n,) or None with each axis's largest |rate| over its rows and, for the groups that peaks
//   (G,) int64 flags (None: all), anywhere on the profiles Ruckig planned for it (the parts
//   later cycles replaced included). Raises RuntimeError naming the Ruckig result, the group
//   and the row when an update fails.
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include <ruckig/ruckig.hpp>

namespace {

// Python's min and max on two floats (the first argument unless the second is strictly
// smaller/larger: the same result as Python, NaN included)
inline double pymin(double a, double b) { return b < a ? b : a; }
inline double pymax(double a, double b) { return b > a ? b : a; }

struct Buffer {
    Py_buffer view{};
    bool held = false;
    ~Buffer() { if (held) PyBuffer_Release(&view); }
    double* d() const { return static_cast<double*>(view.buf); }
    int64_t* i() const { return static_cast<int64_t*>(view.buf); }
};

// a C-contiguous buffer of doubles ('d') or int64 ('q'/'l'), of `count` items (-1: any)
bool get(PyObject* obj, Buffer& b, const char* name, bool integer, bool writable, Py_ssize_t count,
         bool optional = false) {
    if (optional && obj == Py_None) return true;
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &b.view, flags) != 0) {
        PyErr_Format(PyExc_TypeError, "%s: expected a C-contiguous %s array", name,
                     integer ? "int64" : "float64");
        return false;
    }
    b.held = true;
    const char* f = b.view.format ? b.view.format : "B";
    if (*f == '<' || *f == '=' || *f == '@') ++f;
    bool ok = integer ? (b.view.itemsize == 8 && (std::strcmp(f, "q") == 0 || std::strcmp(f, "l") == 0))
                      : (b.view.itemsize == 8 && std::strcmp(f, "d") == 0);
    if (!ok) {
        PyErr_Format(PyExc_TypeError, "%s: expected %s items, got format '%s'", name,
                     integer ? "int64" : "float64", b.view.format);
        return false;
    }
    if (count >= 0 && b.view.len / 8 != count) {
        PyErr_Format(PyExc_ValueError, "%s: %zd items, expected %zd", name, b.view.len / 8, count);
        return false;
    }
    return true;
}

const char* result_name(int result) {
    switch (result) {
        case -1: return "Error (unclassified)";
        case -100: return "ErrorInvalidInput (a state or target is not a number, or beyond a limit)";
        case -101: return "ErrorTrajectoryDuration (the profile is longer than Ruckig's numerical limit)";
        case -104: return "ErrorZeroLimits (a rate, acceleration or jerk limit is zero)";
        case -110: return "ErrorExecutionTimeCalculation";
        case -111: return "ErrorSynchronizationCalculation";
        default: return "an unknown Ruckig result";
    }
}

// the largest |rate| along a phase that starts at rate v and acceleration a with jerk j for t
inline double phase_peak(double v, double a, double j, double t) {
    double peak = std::fabs(v);
    if (t > 0.0) {
        peak = std::fmax(peak, std::fabs(v + a * t + j * t * t / 2));
        if (j != 0.0) {
            const double tau = -a / j;
            if (tau > 0.0 && tau < t) peak = std::fmax(peak, std::fabs(v + a * tau + j * tau * tau / 2));
        }
    }
    return peak;
}

// the largest |rate| anywhere on a DOF's planned profile: its brake pre-phases, its seven phases
// and its final acceleration phases (the whole plan, also what the next cycles will not follow)
double profile_peak(const ruckig::Profile& p) {
    double peak = std::fabs(p.v[7]);
    for (int i = 0; i < 7; ++i) peak = std::fmax(peak, phase_peak(p.v[i], p.a[i], p.j[i], p.t[i]));
    for (const ruckig::BrakeProfile* b : {&p.brake, &p.accel}) {
        if (b->duration > 0.0) {
            for (int i = 0; i < 2; ++i) peak = std::fmax(peak, phase_peak(b->v[i], b->a[i], b->j[i], b->t[i]));
        }
    }
    return peak;
}

struct Failure {
    int result = 0;
    Py_ssize_t group = -1, row = -1;
};

// one group (columns c0..c1) over its rows: the rules, then Ruckig's update
Failure run_group(const double* tq, const double* tv, const double* lo, const double* hi, const double* vmax,
                  const double* amax, const double* jmax, const double* q0, const double* v0, const double* a0,
                  Py_ssize_t n, Py_ssize_t c0, Py_ssize_t c1, Py_ssize_t rows, double cycle_s, double span_s,
                  double* out_q, double* out_v, double* out_a, double* out_fastest, bool want_peak) {
    const size_t m = static_cast<size_t>(c1 - c0);
    ruckig::Ruckig<ruckig::DynamicDOFs> otg(m, cycle_s);
    ruckig::InputParameter<ruckig::DynamicDOFs> inp(m);
    ruckig::Trajectory<ruckig::DynamicDOFs> traj(m);
    std::vector<double> new_q(m), new_v(m), new_a(m), new_j(m), last_q(m), last_v(m);
    size_t section = 0;
    double time = 0.0;
    bool planned = false;
    inp.synchronization = ruckig::Synchronization::None;
    for (size_t i = 0; i < m; ++i) {
        const Py_ssize_t c = c0 + static_cast<Py_ssize_t>(i);
        inp.max_velocity[i] = vmax[c];
        inp.max_acceleration[i] = amax[c];
        inp.max_jerk[i] = jmax[c];
        inp.current_position[i] = q0[c];
        inp.current_velocity[i] = v0[c];
        inp.current_acceleration[i] = a0[c];
        inp.target_acceleration[i] = 0.0;
        out_q[c] = q0[c];
        if (out_v) out_v[c] = v0[c];
        if (out_a) out_a[c] = a0[c];
        if (out_fastest) out_fastest[c] = std::fabs(v0[c]);
    }
    // at rest on its target: the last update left every axis where it was, with rate and
    // acceleration exactly zero; while the targets are held, each update would give that state
    // again (the rules see the same targets and state, Ruckig extrapolates its final state at
    // zero rate), so those rows are copied (Gpredict's and SatNOGS's servos rest most of a pass)
    bool resting = false;
    for (Py_ssize_t k = 1; k < rows; ++k) {
        if (resting) {
            bool held = true;
            for (Py_ssize_t c = c0; c < c1 && held; ++c) {
                held = tq[k * n + c] == tq[(k - 1) * n + c] && (!tv || tv[k * n + c] == tv[(k - 1) * n + c]);
            }
            if (held) {
                for (Py_ssize_t c = c0; c < c1; ++c) {
                    out_q[k * n + c] = out_q[(k - 1) * n + c];
                    if (out_v) out_v[k * n + c] = 0.0;
                    if (out_a) out_a[k * n + c] = 0.0;
                }
                continue;
            }
        }
        for (size_t i = 0; i < m; ++i) {
            const Py_ssize_t c = c0 + static_cast<Py_ssize_t>(i);
            const double qi = inp.current_position[i], vi = inp.current_velocity[i], ai = inp.current_acceleration[i];
            const double lo_i = lo[c], hi_i = hi[c], am = amax[c], jm = jmax[c], vm = vmax[c];
            const double span = vm * span_s;
            double q_t = pymin(pymax(pymin(pymax(tq[k * n + c], lo_i), hi_i), qi - span), qi + span);
            double v_t = tv ? pymin(pymax(tv[k * n + c], -vm), vm) : 0.0;
            if (v_t != 0.0) {
                const double room = v_t > 0 ? hi_i - q_t : q_t - lo_i;
                const double stop_room = pymax(room - am * am / (jm * jm) * std::fabs(v_t), 0.0);
                v_t = std::copysign(pymin(std::fabs(v_t), 0.5 * std::sqrt(2.0 * am * stop_room)), v_t);
                if ((v_t > 0) == (q_t > qi)) {
                    const double d = std::fabs(q_t - qi);
                    const double reach = 0.7 * pymin(std::sqrt(2.0 * am * d), std::pow(d * d * jm, 1.0 / 3.0));
                    v_t = std::copysign(pymin(std::fabs(v_t), pymax(reach, std::fabs(vi))), v_t);
                }
            }
            if (vi != 0.0) {
                const double brake = 1.2 * (vi * vi / (2 * am) + std::fabs(vi) * am / jm + ai * ai / jm)
                                     + std::fabs(vi) * cycle_s;
                const double to_limit = vi > 0 ? hi_i - qi : qi - lo_i;
                if (brake >= to_limit && (vi > 0) == (q_t > qi)) {
                    q_t = vi > 0 ? hi_i : lo_i;
                    v_t = 0.0;
                }
            }
            inp.target_position[i] = q_t;
            inp.target_velocity[i] = v_t;
        }
        // Ruckig's online update (Ruckig::update), written out: a new trajectory when the input
        // differs from the last one (only the targets can: the current state is the one the
        // update itself advanced, the limits are fixed), then the state one cycle further on it
        bool changed = !planned;
        for (size_t i = 0; i < m && !changed; ++i) {
            changed = inp.target_position[i] != last_q[i] || inp.target_velocity[i] != last_v[i];
        }
        if (changed) {
            bool interrupted = false;
            const ruckig::Result result = otg.calculate(inp, traj, interrupted);
            if (result != ruckig::Result::Working && result != ruckig::Result::ErrorPositionalLimits) {
                return Failure{static_cast<int>(result), -1, k};
            }
            for (size_t i = 0; i < m; ++i) {
                last_q[i] = inp.target_position[i];
                last_v[i] = inp.target_velocity[i];
            }
            planned = true;
            time = 0.0;
            if (out_fastest && want_peak) {
                const auto profiles = traj.get_profiles();
                for (size_t i = 0; i < m; ++i) {
                    const Py_ssize_t c = c0 + static_cast<Py_ssize_t>(i);
                    out_fastest[c] = pymax(out_fastest[c], profile_peak(profiles[0][i]));
                }
            }
        }
        time += cycle_s;
        traj.at_time(time, new_q, new_v, new_a, new_j, section);
        inp.current_position = new_q;
        inp.current_velocity = new_v;
        inp.current_acceleration = new_a;
        resting = true;
        for (size_t i = 0; i < m; ++i) {
            const Py_ssize_t c = c0 + static_cast<Py_ssize_t>(i);
            resting = resting && new_q[i] == out_q[(k - 1) * n + c] && new_v[i] == 0.0 && new_a[i] == 0.0;
            out_q[k * n + c] = new_q[i];
            if (out_v) out_v[k * n + c] = new_v[i];
            if (out_a) out_a[k * n + c] = new_a[i];
            if (out_fastest) out_fastest[c] = pymax(out_fastest[c], std::fabs(new_v[i]));
        }
    }
    return Failure{};
}

PyObject* run(PyObject*, PyObject* args) {
    PyObject *o_tq, *o_tv, *o_lo, *o_hi, *o_vmax, *o_amax, *o_jmax, *o_q0, *o_v0, *o_a0, *o_starts, *o_rows;
    PyObject *o_q, *o_v, *o_a, *o_fast, *o_peaks;
    double cycle_s, span_s;
    if (!PyArg_ParseTuple(args, "OOOOOOOOOOOOddOOOOO", &o_tq, &o_tv, &o_lo, &o_hi, &o_vmax, &o_amax, &o_jmax,
                          &o_q0, &o_v0, &o_a0, &o_starts, &o_rows, &cycle_s, &span_s, &o_q, &o_v, &o_a, &o_fast,
                          &o_peaks)) {
        return nullptr;
    }
    Buffer lo;
    if (!get(o_lo, lo, "lo", false, false, -1)) return nullptr;
    const Py_ssize_t n = lo.view.len / 8;
    Buffer tq, tv, hi, vmax, amax, jmax, q0, v0, a0, starts, rows, q, v, a, fast, peaks;
    if (!get(o_tq, tq, "targets_q", false, false, -1)) return nullptr;
    const Py_ssize_t N = n ? tq.view.len / 8 / n : 0;
    if (N * n != tq.view.len / 8) {
        PyErr_Format(PyExc_ValueError, "targets_q: %zd items, not a multiple of %zd axes", tq.view.len / 8, n);
        return nullptr;
    }
    if (!get(o_tv, tv, "targets_v", false, false, N * n, true) || !get(o_hi, hi, "hi", false, false, n) ||
        !get(o_vmax, vmax, "vmax", false, false, n) || !get(o_amax, amax, "amax", false, false, n) ||
        !get(o_jmax, jmax, "jmax", false, false, n) || !get(o_q0, q0, "q0", false, false, n) ||
        !get(o_v0, v0, "v0", false, false, n) || !get(o_a0, a0, "a0", false, false, n) ||
        !get(o_starts, starts, "starts", true, false, -1) || !get(o_q, q, "out_q", false, true, N * n) ||
        !get(o_v, v, "out_v", false, true, N * n, true) || !get(o_a, a, "out_a", false, true, N * n, true) ||
        !get(o_fast, fast, "out_fastest", false, true, n, true)) {
        return nullptr;
    }
    const Py_ssize_t G = starts.view.len / 8 - 1;
    if (G < 0 || !get(o_rows, rows, "rows", true, false, G) || !get(o_peaks, peaks, "peaks", true, false, G, true)) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "starts: expected G + 1 column starts");
        return nullptr;
    }
    for (Py_ssize_t g = 0; g < G; ++g) {
        const int64_t c0 = starts.i()[g], c1 = starts.i()[g + 1], r = rows.i()[g];
        if (c0 < 0 || c1 <= c0 || c1 > n || r < 1 || r > N) {
            PyErr_Format(PyExc_ValueError, "group %zd: columns %lld..%lld of %zd, %lld rows of %zd", g,
                         static_cast<long long>(c0), static_cast<long long>(c1), n, static_cast<long long>(r), N);
            return nullptr;
        }
    }
    Failure failure;
    std::string what;
    Py_BEGIN_ALLOW_THREADS
    try {
        for (Py_ssize_t g = 0; g < G && failure.result == 0; ++g) {
            failure = run_group(tq.d(), tv.held ? tv.d() : nullptr, lo.d(), hi.d(), vmax.d(), amax.d(), jmax.d(),
                                q0.d(), v0.d(), a0.d(), n, starts.i()[g], starts.i()[g + 1], rows.i()[g], cycle_s,
                                span_s, q.d(), v.held ? v.d() : nullptr, a.held ? a.d() : nullptr,
                                fast.held ? fast.d() : nullptr, !peaks.held || peaks.i()[g] != 0);
            if (failure.result != 0) failure.group = g;
        }
    } catch (const std::exception& exc) {
        what = exc.what();
        failure.result = -1;
    }
    Py_END_ALLOW_THREADS
    if (failure.result != 0) {
        PyErr_Format(PyExc_RuntimeError, "Ruckig servo update failed: %s (result %d) in group %zd at row %zd%s%s",
                     result_name(failure.result), failure.result, failure.group, failure.row,
                     what.empty() ? "" : ": ", what.c_str());
        return nullptr;
    }
    Py_RETURN_NONE;
}

// sweep(step, dr, width, period, start_rest, backward, box_lo, box_hi, ends, feasible, out_lo, out_hi)
//   The reachable lag intervals of planner.fastplan._sweep_py, item by item: step, period (B,);
//   dr, width (B, L); box_lo, box_hi (B, L) or None; ends (B,) int64 or None (backward: each item's
//   last sample); feasible (B,) float64 set to 1 or 0; out_lo, out_hi (B, L, 3) or None.
PyObject* sweep(PyObject*, PyObject* args) {
    PyObject *o_step, *o_dr, *o_width, *o_period, *o_blo, *o_bhi, *o_ends, *o_feas, *o_lo, *o_hi;
    int start_rest, backward;
    if (!PyArg_ParseTuple(args, "OOOOppOOOOOO", &o_step, &o_dr, &o_width, &o_period, &start_rest, &backward, &o_blo,
                          &o_bhi, &o_ends, &o_feas, &o_lo, &o_hi)) {
        return nullptr;
    }
    Buffer step, dr, width, period, blo, bhi, ends, feas, out_lo, out_hi;
    if (!get(o_step, step, "step", false, false, -1)) return nullptr;
    const Py_ssize_t B = step.view.len / 8;
    if (!get(o_width, width, "width", false, false, -1)) return nullptr;
    const Py_ssize_t L = B ? width.view.len / 8 / B : 0;
    if (L * B != width.view.len / 8 || (B && L < 1)) {
        PyErr_Format(PyExc_ValueError, "width: %zd items, expected %zd items times the samples", width.view.len / 8, B);
        return nullptr;
    }
    if (!get(o_dr, dr, "dr", false, false, B * L) || !get(o_period, period, "period", false, false, B) ||
        !get(o_blo, blo, "box_lo", false, false, B * L, true) || !get(o_bhi, bhi, "box_hi", false, false, B * L, true) ||
        !get(o_ends, ends, "ends", true, false, B, true) || !get(o_feas, feas, "feasible", false, true, B) ||
        !get(o_lo, out_lo, "out_lo", false, true, B * L * 3, true) ||
        !get(o_hi, out_hi, "out_hi", false, true, B * L * 3, true)) {
        return nullptr;
    }
    if (blo.held != bhi.held || out_lo.held != out_hi.held) {
        PyErr_SetString(PyExc_ValueError, "box_lo and box_hi, and out_lo and out_hi, are given together");
        return nullptr;
    }
    const double inf = HUGE_VAL;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t j = 0; j < B; ++j) {
        const double* w_j = width.d() + j * L;
        const double* dr_j = dr.d() + j * L;
        const double s = step.d()[j];
        const double centre[3] = {-1.0 * period.d()[j], 0.0 * period.d()[j], 1.0 * period.d()[j]};
        const Py_ssize_t first = backward ? L - 1 : 0;
        double lo[3] = {inf, inf, inf}, hi[3] = {-inf, -inf, -inf};
        if (start_rest && !backward) {
            lo[1] = hi[1] = 0.0;
        } else {
            lo[1] = -w_j[first];
            hi[1] = w_j[first];
        }
        auto boxed = [&](Py_ssize_t k) {
            if (!blo.held) return;
            const double bl = blo.d()[j * L + k], bh = bhi.d()[j * L + k];
            for (int c = 0; c < 3; ++c) {
                const double l = lo[c] > bl ? lo[c] : bl, h = hi[c] < bh ? hi[c] : bh;   // numpy maximum, minimum
                if (l > h) { lo[c] = inf; hi[c] = -inf; } else { lo[c] = l; hi[c] = h; }
            }
        };
        auto keep = [&](Py_ssize_t k) {
            if (!out_lo.held) return;
            for (int c = 0; c < 3; ++c) {
                out_lo.d()[(j * L + k) * 3 + c] = lo[c];
                out_hi.d()[(j * L + k) * 3 + c] = hi[c];
            }
        };
        boxed(first);
        keep(first);
        Py_ssize_t prev = first;
        for (Py_ssize_t step_i = 1; step_i < L; ++step_i) {
            const Py_ssize_t k = backward ? L - 1 - step_i : step_i;
            // lag d = q - r: d+ in [d - s - dr, d + s - dr] forward (dr = r(k) - r(k-1)), mirrored backward
            const double shift = backward ? -dr_j[prev] : dr_j[k];
            double dlo[3], dhi[3];
            for (int c = 0; c < 3; ++c) {
                dlo[c] = lo[c] - s - shift;
                dhi[c] = hi[c] + s - shift;
            }
            const double w = w_j[k];
            for (int t = 0; t < 3; ++t) {
                const double tlo = centre[t] - w, thi = centre[t] + w;
                double best_lo = inf, best_hi = -inf;
                for (int c = 0; c < 3; ++c) {
                    const double low = dlo[c] > tlo ? dlo[c] : tlo, high = dhi[c] < thi ? dhi[c] : thi;
                    if (low <= high) {
                        if (low < best_lo) best_lo = low;
                        if (high > best_hi) best_hi = high;
                    }
                }
                lo[t] = best_lo;
                hi[t] = best_hi;
            }
            if (ends.held && backward && ends.i()[j] == k) {
                lo[0] = lo[2] = inf;
                hi[0] = hi[2] = -inf;
                lo[1] = -w;
                hi[1] = w;
            }
            boxed(k);
            keep(k);
            prev = k;
        }
        feas.d()[j] = (std::isfinite(lo[0]) || std::isfinite(lo[1]) || std::isfinite(lo[2])) ? 1.0 : 0.0;
    }
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

// stepping(q_ref, t_s, threshold_deg, cycle_s, index)
//   Gpredict's (and SatNOGS's) rule of planner.baselines._stepping_index_py: every cycle_s the
//   reference row is sent when an axis is more than the threshold from the last row sent; index
//   (N,) int64 is set to the row each sample's target comes from. q_ref (N, n), t_s (N,).
PyObject* stepping(PyObject*, PyObject* args) {
    PyObject *o_q, *o_t, *o_index;
    double threshold, cycle_s;
    if (!PyArg_ParseTuple(args, "OOddO", &o_q, &o_t, &threshold, &cycle_s, &o_index)) return nullptr;
    Buffer q, t, index;
    if (!get(o_t, t, "t_s", false, false, -1)) return nullptr;
    const Py_ssize_t N = t.view.len / 8;
    if (!get(o_q, q, "q_ref", false, false, -1) || !get(o_index, index, "index", true, true, N)) return nullptr;
    const Py_ssize_t n = N ? q.view.len / 8 / N : 0;
    if (n * N != q.view.len / 8) {
        PyErr_Format(PyExc_ValueError, "q_ref: %zd items, expected %zd samples times the axes", q.view.len / 8, N);
        return nullptr;
    }
    Py_ssize_t sent = 0;
    double next_cycle = 0.0;
    for (Py_ssize_t k = 0; k < N; ++k) {
        if (t.d()[k] >= next_cycle - 1e-9) {
            for (Py_ssize_t i = 0; i < n; ++i) {
                if (std::fabs(q.d()[k * n + i] - q.d()[sent * n + i]) > threshold) {
                    sent = k;
                    break;
                }
            }
            next_cycle += cycle_s;
        }
        index.i()[k] = sent;
    }
    Py_RETURN_NONE;
}

// segment(t, q, v, a, vmax, amax, jmax) -> None or (k, kind, duration, result, message)
//   The steps of timing._segment_steps_py: t (M,) the setpoint instants, q, v, a (M, n) the
//   states on the knots' constant-jerk motion, rows 1.. overwritten with where each Ruckig step
//   (from row k to row k + 1, minimum_duration the interval, Ruckig with throw_error as the Python
//   module has it) ends. On the first step that fails: its k, kind 0 (Ruckig raised: message)
//   or 1 (its result is not Working/Finished or its duration does not fit the slot: duration,
//   result).
PyObject* segment(PyObject*, PyObject* args) {
    PyObject *o_t, *o_q, *o_v, *o_a, *o_vmax, *o_amax, *o_jmax;
    if (!PyArg_ParseTuple(args, "OOOOOOO", &o_t, &o_q, &o_v, &o_a, &o_vmax, &o_amax, &o_jmax)) return nullptr;
    Buffer t, q, v, a, vmax, amax, jmax;
    if (!get(o_t, t, "t", false, false, -1) || !get(o_vmax, vmax, "vmax", false, false, -1)) return nullptr;
    const Py_ssize_t M = t.view.len / 8, n = vmax.view.len / 8;
    if (!get(o_amax, amax, "amax", false, false, n) || !get(o_jmax, jmax, "jmax", false, false, n) ||
        !get(o_q, q, "q", false, true, M * n) || !get(o_v, v, "v", false, true, M * n) ||
        !get(o_a, a, "a", false, true, M * n)) {
        return nullptr;
    }
    Py_ssize_t fail = -1;
    int kind = 0, res = 0;
    double duration = 0.0;
    std::string message;
    Py_BEGIN_ALLOW_THREADS
    const size_t m = static_cast<size_t>(n);
    ruckig::Ruckig<ruckig::DynamicDOFs, ruckig::StandardVector, true> otg(m);
    ruckig::InputParameter<ruckig::DynamicDOFs> inp(m);
    ruckig::Trajectory<ruckig::DynamicDOFs> traj(m);
    std::vector<double> p(m), pv(m), pa(m);
    for (size_t i = 0; i < m; ++i) {
        inp.max_velocity[i] = vmax.d()[i];
        inp.max_acceleration[i] = amax.d()[i];
        inp.max_jerk[i] = jmax.d()[i];
    }
    double *Q = q.d(), *V = v.d(), *A = a.d();
    for (Py_ssize_t k = 0; k + 1 < M; ++k) {
        const double dt = t.d()[k + 1] - t.d()[k];
        for (size_t i = 0; i < m; ++i) {
            inp.current_position[i] = Q[k * n + i];
            inp.current_velocity[i] = V[k * n + i];
            inp.current_acceleration[i] = A[k * n + i];
            inp.target_position[i] = Q[(k + 1) * n + i];
            inp.target_velocity[i] = V[(k + 1) * n + i];
            inp.target_acceleration[i] = A[(k + 1) * n + i];
        }
        inp.minimum_duration = dt;
        ruckig::Result result;
        try {
            result = otg.calculate(inp, traj);
        } catch (const std::exception& exc) {
            fail = k;
            kind = 0;
            message = exc.what();
            break;
        }
        if ((result != ruckig::Result::Working && result != ruckig::Result::Finished) ||
            traj.get_duration() > dt * (1 + 1e-6) + 1e-9) {
            fail = k;
            kind = 1;
            duration = traj.get_duration();
            res = static_cast<int>(result);
            break;
        }
        traj.at_time(dt, p, pv, pa);
        for (size_t i = 0; i < m; ++i) {
            Q[(k + 1) * n + i] = p[i];
            V[(k + 1) * n + i] = pv[i];
            A[(k + 1) * n + i] = pa[i];
        }
    }
    Py_END_ALLOW_THREADS
    if (fail < 0) Py_RETURN_NONE;
    return Py_BuildValue("(nidis)", fail, kind, duration, res, message.c_str());
}

PyMethodDef methods[] = {
    {"run", run, METH_VARARGS, "Step Ruckig servos through a target table (see planner/_loops.cpp)."},
    {"stepping", stepping, METH_VARARGS, "Gpredict's target rule (see planner/_loops.cpp)."},
    {"sweep", sweep, METH_VARARGS, "The fast plan's reachable-lag sweep (see planner/_loops.cpp)."},
    {"segment", segment, METH_VARARGS, "The Ruckig steps of the setpoints on a knot motion (see planner/_loops.cpp)."},
    {nullptr, nullptr, 0, nullptr},
};

PyModuleDef module = {PyModuleDef_HEAD_INIT, "planner._loops", "Loops of the planner, compiled (planner/_loops.cpp).", -1,
                      methods};

}  // namespace

PyMODINIT_FUNC PyInit__loops() { return PyModule_Create(&module); }
