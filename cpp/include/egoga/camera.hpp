#pragma once
/// Camera model, bird's-eye-view (BEV) grid and the inverse-perspective map between them.

#include <cstdint>
#include <string>
#include <vector>

#include "egoga/cost.hpp"
#include "egoga/types.hpp"

namespace egoga {

/// Pinhole camera and its mounting on the vehicle.
///
/// The vehicle frame (REP-103) has its origin on the road plane straight below the camera. The
/// camera sits at height `height` and is rotated from a level, forward-looking camera by `pitch`
/// (positive: optical axis tilted down towards the road) and then `roll` (about the optical axis,
/// positive: clockwise as seen from behind the camera).
struct CameraConfig {
  int width = 0;        ///< image width [px]
  int height_px = 0;    ///< image height [px]
  double fx = 0.0;      ///< focal length along u [px]
  double fy = 0.0;      ///< focal length along v [px]
  double cx = 0.0;      ///< principal point u [px]
  double cy = 0.0;      ///< principal point v [px]
  double height = 1.65; ///< camera height above the road [m] (KITTI: 1.65)
  double pitch = 0.0;   ///< downward tilt of the optical axis [rad]
  double roll = 0.0;    ///< roll about the optical axis [rad]
  /// Rows at the bottom of the image that show the vehicle itself (its bonnet), not the scene: the BEV
  /// reads none of them (build_bev_map), nor does the Python image front end. 0: none.
  int vehicle_rows = 0;
  /// The vehicle anywhere in the image (a bonnet's curved edge, a mount, a wiper at rest, a logo burned
  /// in): width * height_px bytes, row-major, 0 where a pixel shows the vehicle and non-zero where it shows
  /// the scene, as OpenCV's and COLMAP's masks are read. Empty: every pixel above vehicle_rows shows the
  /// scene. The BEV reads none of the vehicle's pixels, as none of vehicle_rows (scene_pixels).
  std::vector<std::uint8_t> scene_mask;
  /// Throws ConfigError if a value is missing, non-finite or out of range.
  void check() const;
};

/// The pixels of `cam`'s image that show the scene: width * height_px bytes, 1 where neither vehicle_rows
/// nor scene_mask marks the vehicle, 0 where one does; empty where neither marks a pixel.
std::vector<std::uint8_t> scene_pixels(const CameraConfig& cam);

/// How the BEV is made from each frame.
enum class BevMode : int {
  kProject = 0,  ///< forward camera: inverse perspective mapping onto the road plane
  kImage = 1,    ///< camera looking straight down at a planar floor: the image is the BEV
};

/// Metric extent and resolution of the BEV grid (vehicle frame).
///
/// Defaults (KITTI-sized): 0.10 m cells from 5 to 25 m ahead and 4 m to either side, a 200 x 80
/// grid. Nearer than ~6 m the road leaves a KITTI image; beyond ~25 m one image row spans more than
/// 0.3 m of road, so far cells only repeat interpolated pixels, and the planar-road assumption
/// fails more often. Wider than +-4 m the grid takes in parked cars and facades, which stand above
/// the road and move faster than it on the BEV (KITTI 07: segment error 34 % at +-8 m, 11 % at +-4 m).
/// 0.10 m keeps the cost at ~16k cells per candidate while the bilinear sample still resolves
/// motions far below one cell.
struct BevConfig {
  BevMode mode = BevMode::kProject;
  double res = 0.10;     ///< cell size [m]
  double x_min = 5.0;    ///< nearest forward distance [m]
  double x_max = 25.0;   ///< farthest forward distance [m]
  double y_min = -4.0;   ///< rightmost lateral offset [m]
  double y_max = 4.0;    ///< leftmost lateral offset [m]
  /// kImage only: metres per image pixel on the floor (0: derive from height / fx). build_bev_map refuses
  /// a cell size outside float's normal range and a principal point far off the image (kMaxImageGridOffset).
  double floor_res = 0.0;
  /// Anti-aliasing: each cell averages supersample x supersample image samples spread over its
  /// footprint (kProject only). Near the car a 0.1 m cell covers ~14 x 5 KITTI pixels; sampling its
  /// centre alone aliases fine road texture differently in consecutive frames.
  int supersample = 4;
  /// Throws ConfigError if the extent is empty or the grid is absurdly large.
  void check() const;
};

/// The inverse-perspective map of one camera: for each BEV cell the image point it samples.
struct BevMap {
  BevGrid grid;                       ///< grid geometry used by the cost
  int image_width = 0;                ///< expected frame width [px]
  int image_height = 0;               ///< expected frame height [px]
  int taps = 1;                       ///< image samples averaged per cell (supersample^2)
  std::vector<float> map_u;           ///< image u of tap t of cell i at [t * cells + i]
  std::vector<float> map_v;           ///< image v of tap t of cell i at [t * cells + i]
  std::vector<std::uint8_t> valid;    ///< 1 where the cell sees the road inside the image
  std::vector<std::uint8_t> valid4;   ///< 1 where the cell and its +1 row/col neighbours are valid
  std::vector<std::int32_t> cells;    ///< indices of valid cells, ascending (the reference cells of eq. 10)
};

/// The most cells a BEV grid may have, in either mode (BevConfig::check for kProject, build_bev_map for
/// kImage, whose grid is the image): the backends count cells, and index the three BEV slots, in int.
constexpr double kMaxBevCells = 16.0e6;

/// BevMode::kImage: build_bev_map refuses a camera whose image edges lie farther than this from the
/// principal point (the vehicle origin) [px]. The warp works in float cell coordinates, which resolve
/// 1/128 cell there (1e7 px: a cell, and nothing moved).
constexpr double kMaxImageGridOffset = 65536.0;

/// Throws FrameError unless `image` has pixel data, a valid stride and the map's image size (the
/// one frame check, used by the estimator and by every backend's direct entry points).
void check_frame(const ImageView& image, const BevMap& map);

/// Project a road point (vehicle frame, z = 0) into the image; returns false behind the camera.
bool project_road_point(const CameraConfig& cam, double x, double y, double* u, double* v);

/// Build the BEV map of a camera (kProject: inverse perspective mapping; kImage: identity).
BevMap build_bev_map(const CameraConfig& cam, const BevConfig& bev);

/// The map's valid cells over the image pixels their samples fall in: how many cells share one
/// pixel's information (KITTI's 1226 x 370 camera 0.23, the built-in road's 620 x 188 0.66).
double bev_cells_per_pixel(const BevMap& m);

/// Rotation R_vehicle_camera (row-major 3x3) of the mounting: columns are the camera axes in
/// the vehicle frame.
void mounting_rotation(const CameraConfig& cam, double R[9]);

}  // namespace egoga
