pub mod adam;
pub mod config;
pub mod gae;
pub mod head;
pub mod loss;
pub mod mlp;
pub mod normalize;
pub mod real;
