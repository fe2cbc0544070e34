#include "hagil/client.h"

#include <chrono>
#include <cstdio>

namespace hagil {

namespace pb = hagil::v1;

Error::Error(grpc::StatusCode code, const std::string& message)
    : std::runtime_error(StatusCodeName(code) + ": " + message), code_(code) {}

std::string Error::code_name() const { return StatusCodeName(code_); }

std::string Describe(const Hand& hand) {
  char buf[512];
  if (!hand.unknown) {
    std::snprintf(buf, sizeof buf, "%s (%.2f)", hand.label.c_str(), hand.score);
    return buf;
  }
  char below[64] = "";
  if (hand.has_unknown_threshold) std::snprintf(below, sizeof below, " < %.2f", hand.unknown_threshold);
  std::snprintf(buf, sizeof buf, "unknown (closest: %s, %.2f; known-ness %.2f%s)", hand.label.c_str(), hand.score,
                hand.knownness, below);
  return buf;
}

std::string StatusCodeName(grpc::StatusCode code) {
  switch (code) {
    case grpc::StatusCode::OK: return "OK";
    case grpc::StatusCode::CANCELLED: return "CANCELLED";
    case grpc::StatusCode::UNKNOWN: return "UNKNOWN";
    case grpc::StatusCode::INVALID_ARGUMENT: return "INVALID_ARGUMENT";
    case grpc::StatusCode::DEADLINE_EXCEEDED: return "DEADLINE_EXCEEDED";
    case grpc::StatusCode::NOT_FOUND: return "NOT_FOUND";
    case grpc::StatusCode::ALREADY_EXISTS: return "ALREADY_EXISTS";
    case grpc::StatusCode::PERMISSION_DENIED: return "PERMISSION_DENIED";
    case grpc::StatusCode::RESOURCE_EXHAUSTED: return "RESOURCE_EXHAUSTED";
    case grpc::StatusCode::FAILED_PRECONDITION: return "FAILED_PRECONDITION";
    case grpc::StatusCode::ABORTED: return "ABORTED";
    case grpc::StatusCode::OUT_OF_RANGE: return "OUT_OF_RANGE";
    case grpc::StatusCode::UNIMPLEMENTED: return "UNIMPLEMENTED";
    case grpc::StatusCode::INTERNAL: return "INTERNAL";
    case grpc::StatusCode::UNAVAILABLE: return "UNAVAILABLE";
    case grpc::StatusCode::DATA_LOSS: return "DATA_LOSS";
    case grpc::StatusCode::UNAUTHENTICATED: return "UNAUTHENTICATED";
    default: return "STATUS_" + std::to_string(static_cast<int>(code));
  }
}

namespace {

void Check(const grpc::Status& status) {
  if (!status.ok()) throw Error(status.error_code(), status.error_message());
}

void FillLandmarks(const Landmarks& in, pb::LandmarkArray* out) {
  if (in.dims != 2 && in.dims != 3) throw Error(grpc::StatusCode::INVALID_ARGUMENT, "dims must be 2 or 3");
  if (in.values.size() % (21 * static_cast<size_t>(in.dims)) != 0) {
    throw Error(grpc::StatusCode::INVALID_ARGUMENT, "landmark values must be a multiple of 21 x dims");
  }
  out->set_dims(in.dims);
  out->mutable_values()->Assign(in.values.begin(), in.values.end());
}

Hand ToHand(const pb::HandPrediction& h) {
  Hand hand;
  hand.input_index = h.input_index();
  hand.label = h.label();
  hand.score = h.score();
  for (const auto& s : h.top_k()) hand.top_k.push_back({s.label(), s.score()});
  hand.unknown = h.unknown();
  hand.knownness = h.knownness();
  hand.has_unknown_threshold = h.has_unknown_threshold();
  hand.unknown_threshold = h.unknown_threshold();
  return hand;
}

Prediction ToPrediction(const pb::PredictResponse& r) {
  Prediction p;
  p.model_id = r.model_id();
  p.model_version = r.model_version();
  for (const auto& h : r.hands()) p.hands.push_back(ToHand(h));
  p.images_without_hand.assign(r.images_without_hand().begin(), r.images_without_hand().end());
  return p;
}

std::shared_ptr<grpc::ChannelCredentials> Credentials(const ClientOptions& o) {
  if (!o.tls) return grpc::InsecureChannelCredentials();
  grpc::SslCredentialsOptions ssl;
  ssl.pem_root_certs = o.root_certs_pem;
  ssl.pem_cert_chain = o.client_cert_pem;
  ssl.pem_private_key = o.client_key_pem;
  return grpc::SslCredentials(ssl);
}

}  // namespace

Client::Client(ClientOptions options) : options_(std::move(options)) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(64 * 1024 * 1024);
  args.SetMaxSendMessageSize(64 * 1024 * 1024);
  if (!options_.tls_server_name.empty()) args.SetSslTargetNameOverride(options_.tls_server_name);
  channel_ = grpc::CreateCustomChannel(options_.target, Credentials(options_), args);
  stub_ = pb::GestureService::NewStub(channel_);
}

void Client::Prepare(grpc::ClientContext& context, double timeout_seconds) const {
  if (!options_.token.empty()) context.AddMetadata("authorization", "Bearer " + options_.token);
  if (timeout_seconds > 0) {
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::microseconds(static_cast<int64_t>(timeout_seconds * 1e6)));
  }
}

Prediction Client::Predict(const Landmarks& hands, const std::string& model_id, uint32_t top_k,
                           uint64_t version) {
  pb::PredictRequest request;
  request.set_model_id(model_id);
  request.set_version(version);
  request.set_top_k(top_k);
  FillLandmarks(hands, request.mutable_landmarks());
  pb::PredictResponse response;
  grpc::ClientContext context;
  Prepare(context, options_.timeout_seconds);
  Check(stub_->Predict(&context, request, &response));
  return ToPrediction(response);
}

Prediction Client::PredictImages(const std::vector<std::string>& encoded_images, const std::string& model_id,
                                 uint32_t top_k, uint64_t version) {
  pb::PredictRequest request;
  request.set_model_id(model_id);
  request.set_version(version);
  request.set_top_k(top_k);
  for (const auto& data : encoded_images) request.add_images()->set_data(data);
  pb::PredictResponse response;
  grpc::ClientContext context;
  Prepare(context, options_.timeout_seconds);
  Check(stub_->Predict(&context, request, &response));
  return ToPrediction(response);
}

void Client::StreamPredict(const std::vector<std::string>& frames, const StreamOptions& options,
                           const std::function<void(const Prediction&)>& on_frame) {
  grpc::ClientContext context;
  Prepare(context, options_.timeout_seconds * (1.0 + static_cast<double>(frames.size())));
  auto stream = stub_->StreamPredict(&context);
  pb::StreamPredictRequest config;
  auto* c = config.mutable_config();
  c->set_model_id(options.model_id);
  c->set_version(options.version);
  c->set_smoothing_window(options.smoothing_window);
  c->set_top_k(options.top_k);
  c->set_skip_bad_frames(options.skip_bad_frames);
  bool open = stream->Write(config);
  // One frame in, one response out: the server answers in order, so reading after each write keeps
  // at most one frame in flight (a robot's camera loop works the same way).
  pb::StreamPredictResponse response;
  int64_t t = 0;
  for (const auto& image : frames) {
    if (!open) break;
    pb::StreamPredictRequest frame;
    frame.mutable_frame()->set_image(image);
    frame.mutable_frame()->set_timestamp_ms(t += 33);
    if (!stream->Write(frame) || !stream->Read(&response)) {
      open = false;
      break;
    }
    Prediction p;
    p.model_version = response.model_version();
    p.frame_index = response.frame_index();
    p.error = response.error();
    for (const auto& h : response.hands()) p.hands.push_back(ToHand(h));
    if (on_frame) on_frame(p);
  }
  stream->WritesDone();
  while (stream->Read(&response)) {
  }
  Check(stream->Finish());
}

Version Client::AddClass(const std::string& model_id, const std::map<std::string, ClassSamples>& classes,
                         const std::function<void(const Progress&)>& on_progress, const std::string& note) {
  pb::AddClassRequest request;
  request.set_model_id(model_id);
  request.set_note(note);
  for (const auto& [name, samples] : classes) {
    auto* cls = request.add_classes();
    cls->set_name(name);
    if (!samples.landmarks.values.empty()) FillLandmarks(samples.landmarks, cls->mutable_landmarks());
    for (const auto& data : samples.images) cls->add_images()->set_data(data);
  }
  grpc::ClientContext context;
  Prepare(context, options_.train_timeout_seconds);
  auto reader = stub_->AddClass(&context, request);
  pb::AddClassProgress msg;
  Version committed;
  while (reader->Read(&msg)) {
    Progress p;
    p.stage = pb::AddClassProgress::Stage_Name(msg.stage());
    p.queue_position = msg.queue_position();
    p.images_done = msg.images_done();
    p.images_total = msg.images_total();
    p.epoch = msg.epoch();
    p.epochs = msg.epochs();
    p.loss = msg.loss();
    p.message = msg.message();
    if (on_progress) on_progress(p);
    if (msg.stage() == pb::AddClassProgress::COMMITTED) {
      const auto& v = msg.version();
      committed.model_id = v.model_id();
      committed.version = v.version();
      committed.class_names.assign(v.class_names().begin(), v.class_names().end());
      committed.content_hash = v.content_hash();
    }
  }
  Check(reader->Finish());
  if (committed.version == 0) throw Error(grpc::StatusCode::INTERNAL, "AddClass ended without COMMITTED");
  return committed;
}

ExportedModel Client::ExportVersion(const std::string& model_id, uint64_t version, const std::string& target) {
  pb::ExportVersionRequest request;
  request.set_model_id(model_id);
  request.set_version(version);
  request.set_format("onnx");
  request.set_target(target);
  pb::ExportVersionResponse response;
  grpc::ClientContext context;
  Prepare(context, options_.timeout_seconds);
  Check(stub_->ExportVersion(&context, request, &response));
  ExportedModel out;
  out.model_id = response.model_id();
  out.version = response.version();
  out.target = response.target();
  out.onnx = response.model();
  out.sha256 = response.sha256();
  out.class_names.assign(response.class_names().begin(), response.class_names().end());
  return out;
}

}  // namespace hagil
