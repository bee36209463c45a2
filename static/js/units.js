// Angles for the therapist: clinical flexion in degrees (docs/conventions.md, REFERENCE frames).
//   hip flexion  = pi/2 - th1   (th1: the model's hip angle, hip_rad)
//   knee flexion = th2          (knee_rad)
// Amplitudes are differences, so they convert by the factor alone.

export const DEG = 180 / Math.PI;

export function hipFlexionDeg(hipRad) { return (Math.PI / 2 - hipRad) * DEG; }
export function hipRadFromFlexionDeg(deg) { return Math.PI / 2 - deg / DEG; }
export function kneeFlexionDeg(kneeRad) { return kneeRad * DEG; }
export function kneeRadFromFlexionDeg(deg) { return deg / DEG; }

// A [low, high] range of the model's angle as a flexion range in degrees, [low, high].
export function flexionRangeDeg(joint, rangeRad) {
  if (joint === "hip") return [hipFlexionDeg(rangeRad[1]), hipFlexionDeg(rangeRad[0])];
  return [kneeFlexionDeg(rangeRad[0]), kneeFlexionDeg(rangeRad[1])];
}

export function fmt(value, digits = 1) {
  return value === null || value === undefined || !Number.isFinite(value) ? "–" : value.toFixed(digits);
}
