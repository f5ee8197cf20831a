//! The value of each optional request field left out: the schema reads it (`#[schema(default
//! = ...)]`) and so does the code that fills the field in, so each default is stated once.

pub fn stability_points() -> u32 {
    7
}
pub fn frf_f_min_hz() -> f64 {
    0.1
}
pub fn frf_f_max_hz() -> f64 {
    50.0
}
pub fn frf_points() -> u32 {
    400
}
pub fn preview_duration_s() -> f64 {
    5.0
}
pub fn preview_points() -> u32 {
    250
}

pub fn identify_modes() -> u32 {
    3
}
pub fn tune_payload_min_kg() -> f64 {
    0.0
}
pub fn tune_payload_max_kg() -> f64 {
    rt_core::params::MAX_PAYLOAD_KG
}
pub fn tune_payloads() -> u32 {
    4
}
pub fn tune_kc_min() -> f64 {
    0.1
}
pub fn tune_kc_max() -> f64 {
    4.0
}
pub fn tune_df_min() -> f64 {
    0.2
}
pub fn tune_df_max() -> f64 {
    4.0
}
pub fn tune_points() -> u32 {
    40
}
pub fn tune_modes() -> u32 {
    2
}
pub fn tune_margin() -> f64 {
    1e-4
}
pub fn tune_verify() -> u32 {
    5
}
