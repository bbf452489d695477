//! The parametric body model of empose: loading SMPL-layout `.npz` files and the
//! open default model, forward kinematics over a generic kinematic tree, linear
//! blend skinning of the whole mesh or of only the vertices a caller needs, and
//! the reverse-mode derivatives of those vertices with respect to root
//! orientation, every joint rotation, translation and shape; and the model as
//! a skinned glTF (`gltf`) for viewers and Blender. It knows nothing
//! about sensors: the sensor crate asks it for a few vertices and hands back
//! dL/dv, and this crate turns that into dL/dOmega.

pub mod gltf;
pub mod kinematics;
mod load;
pub mod mesh;
pub mod model;
mod shape;
pub mod skinning;
mod wide;

pub use kinematics::{Kinematics, Pose, PoseGradient};
pub use model::{BodyModel, ModelError, UpAxis, OPEN_MODEL_ID};
pub use skinning::{pose_bodies, pose_body, PosedBody, SubsetState, VertexSubset};

pub use empose_math::{rotation, Mat3, Vec3};
