// A small C++ client of hagil.v1.GestureService: Predict (landmarks or an encoded image),
// StreamPredict (video frames), AddClass with streamed progress; bearer token and TLS options.
//
// Every call takes the client's deadline and throws hagil::Error (with the gRPC status code and
// the server's message) when the call fails, so a robot's node can react to UNAUTHENTICATED,
// NOT_FOUND, UNAVAILABLE, ... by code.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include <grpcpp/grpcpp.h>

#include "hagil/v1/gesture_service.grpc.pb.h"

namespace hagil {

struct ClientOptions {
  std::string target = "127.0.0.1:50051";  // host:port
  std::string token;                        // bearer token; empty: send none
  bool tls = false;                         // TLS channel (server certificate checked)
  std::string root_certs_pem;               // CA bundle for TLS; empty: the system's roots
  std::string client_cert_pem;              // mutual TLS: this client's certificate chain ...
  std::string client_key_pem;               // ... and its private key
  std::string tls_server_name;              // override the name checked in the certificate
  double timeout_seconds = 30.0;            // deadline of each unary call
  double train_timeout_seconds = 600.0;     // deadline of an AddClass call
};

// A failed call: the gRPC status code and the server's message.
class Error : public std::runtime_error {
 public:
  Error(grpc::StatusCode code, const std::string& message);
  grpc::StatusCode code() const { return code_; }
  // "UNAUTHENTICATED", "NOT_FOUND", ...
  std::string code_name() const;

 private:
  grpc::StatusCode code_;
};

std::string StatusCodeName(grpc::StatusCode code);

// N hands as one flat row-major array (hand, landmark, coordinate): N x 21 x dims floats.
struct Landmarks {
  std::vector<float> values;
  uint32_t dims = 3;
  size_t hands() const { return values.size() / (21 * static_cast<size_t>(dims)); }
};

struct ClassScore {
  std::string label;
  float score = 0.0f;
};

struct Hand {
  uint32_t input_index = 0;  // which input (landmark row, or image) the hand came from
  std::string label;         // top class (smoothed in a stream with smoothing)
  float score = 0.0f;
  std::vector<ClassScore> top_k;
  bool unknown = false;                 // open set: looks like none of the taught classes
  float knownness = 0.0f;               // higher = more like a taught class
  bool has_unknown_threshold = false;   // false: no threshold, nothing is called unknown
  float unknown_threshold = 0.0f;
};

// How every client shows one answer: "a (0.97)", or "unknown (closest: a, 0.41; known-ness 0.52 < 0.71)"
// (the Python client's hagil_client.describe_hand writes the same text).
std::string Describe(const Hand& hand);

struct Prediction {
  std::string model_id;
  uint64_t model_version = 0;
  std::vector<Hand> hands;
  std::vector<uint32_t> images_without_hand;
  uint64_t frame_index = 0;  // StreamPredict only
  std::string error;         // StreamPredict with skip_bad_frames: why the frame was skipped
};

struct Progress {
  std::string stage;  // QUEUED, EXTRACTING, TRAINING, EVALUATING, COMMITTED
  uint32_t queue_position = 0;
  uint32_t images_done = 0, images_total = 0;
  uint32_t epoch = 0, epochs = 0;
  float loss = 0.0f;
  std::string message;
};

struct Version {
  std::string model_id;
  uint64_t version = 0;
  std::vector<std::string> class_names;
  std::string content_hash;
};

// Samples of one new class: landmark rows and/or encoded images.
struct ClassSamples {
  Landmarks landmarks;
  std::vector<std::string> images;
};

struct ExportedModel {
  std::string model_id;
  uint64_t version = 0;
  std::string target;
  std::string onnx;    // the serialised model
  std::string sha256;  // "sha256:<hex>" of `onnx`
  std::vector<std::string> class_names;
};

struct StreamOptions {
  std::string model_id;
  uint64_t version = 0;
  uint32_t smoothing_window = 0;
  uint32_t top_k = 0;
  bool skip_bad_frames = false;
};

class Client {
 public:
  explicit Client(ClientOptions options);

  // Classify landmark rows (one hand each). model_id empty: "default"; version 0: current.
  Prediction Predict(const Landmarks& hands, const std::string& model_id = "", uint32_t top_k = 0,
                     uint64_t version = 0);
  // Classify the hands found in encoded images (JPEG, PNG, ...).
  Prediction PredictImages(const std::vector<std::string>& encoded_images, const std::string& model_id = "",
                           uint32_t top_k = 0, uint64_t version = 0);
  // Send video frames (encoded images) in order; `on_frame` gets one Prediction per frame, as it comes.
  void StreamPredict(const std::vector<std::string>& frames, const StreamOptions& options,
                     const std::function<void(const Prediction&)>& on_frame);
  // Teach new classes (one task); `on_progress` sees every stage; returns the committed version.
  Version AddClass(const std::string& model_id, const std::map<std::string, ClassSamples>& classes,
                   const std::function<void(const Progress&)>& on_progress = nullptr,
                   const std::string& note = "");

  // The version (0: current) as a standalone ONNX model (needs the 'teach' role). target: "" (the
  // default, "onnxruntime") or "edge". Save it and run it with onnxruntime when the server is away.
  ExportedModel ExportVersion(const std::string& model_id = "", uint64_t version = 0,
                              const std::string& target = "");

  hagil::v1::GestureService::Stub& stub() { return *stub_; }

 private:
  void Prepare(grpc::ClientContext& context, double timeout_seconds) const;

  ClientOptions options_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<hagil::v1::GestureService::Stub> stub_;
};

}  // namespace hagil
