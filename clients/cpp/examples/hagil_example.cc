// hagil_example: teach and query a hagil server from C++ (what a ROS 2 node would do).
//
//   hagil_example [--target HOST:PORT] [--token T | --token-file F] [--tls [--ca PEM] [--server-name N]]
//                 [--model ID] COMMAND ARGS...
//   add-class NAME=LANDMARKS.txt ...   teach classes (one task), printing progress
//   predict LANDMARKS.txt              classify landmark rows
//   predict-image IMAGE ...            classify the hands in images
//   stream IMAGE ...                   StreamPredict: the images as video frames
//   bench LANDMARKS.txt [REPEAT]       Predict of one hand REPEAT times: p50 / p90 latency
//   export OUT.onnx [TARGET]           ExportVersion: save the current version as an ONNX model
//
// LANDMARKS.txt: one hand per line, 21 x 3 (or 21 x 2) whitespace-separated floats, MediaPipe's
// image-normalised coordinates. A failed call prints "error CODE: message" and exits with 3.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <sstream>
#include <string>
#include <vector>

#include "hagil/client.h"

namespace {

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("cannot read " + path);
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

hagil::Landmarks ReadLandmarks(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot read " + path);
  hagil::Landmarks lm;
  std::string line;
  size_t width = 0;
  while (std::getline(in, line)) {
    std::istringstream row(line);
    std::vector<float> values;
    float v;
    while (row >> v) values.push_back(v);
    if (values.empty()) continue;
    if (values.size() != 63 && values.size() != 42) {
      throw std::runtime_error(path + ": a line must hold 63 or 42 numbers, got " + std::to_string(values.size()));
    }
    if (width != 0 && values.size() != width) throw std::runtime_error(path + ": lines of different lengths");
    width = values.size();
    lm.values.insert(lm.values.end(), values.begin(), values.end());
  }
  if (width == 0) throw std::runtime_error(path + ": no landmarks");
  lm.dims = static_cast<uint32_t>(width / 21);
  return lm;
}

void PrintHand(const std::string& prefix, const hagil::Hand& h) {
  std::printf("%s label=%s score=%.6f top=", prefix.c_str(), h.label.c_str(), h.score);
  for (size_t i = 0; i < h.top_k.size(); ++i) {
    std::printf("%s%s:%.6f", i ? "," : "", h.top_k[i].label.c_str(), h.top_k[i].score);
  }
  std::printf(" unknown=%d knownness=%.6f\n  shown: %s\n", h.unknown ? 1 : 0, h.knownness,
              hagil::Describe(h).c_str());
}

int Usage() {
  std::cerr << "usage: hagil_example [--target HOST:PORT] [--token T | --token-file F] [--tls [--ca PEM]"
               " [--server-name N]] [--model ID] add-class|predict|predict-image|stream|bench|export ARGS...\n";
  return 2;
}

int Run(hagil::Client& client, const std::string& model, const std::string& command,
        const std::vector<std::string>& args) {
  if (command == "add-class") {
    std::map<std::string, hagil::ClassSamples> classes;
    for (const auto& a : args) {
      auto eq = a.find('=');
      if (eq == std::string::npos) throw std::runtime_error("add-class takes NAME=LANDMARKS.txt, got " + a);
      classes[a.substr(0, eq)].landmarks = ReadLandmarks(a.substr(eq + 1));
    }
    auto version = client.AddClass(model, classes, [](const hagil::Progress& p) {
      std::printf("progress %s", p.stage.c_str());
      if (p.stage == "TRAINING") std::printf(" epoch=%u/%u loss=%.4f", p.epoch, p.epochs, p.loss);
      if (p.stage == "QUEUED") std::printf(" position=%u", p.queue_position);
      if (!p.message.empty()) std::printf(" message=\"%s\"", p.message.c_str());
      std::printf("\n");
      std::fflush(stdout);
    });
    std::string names;
    for (const auto& n : version.class_names) names += (names.empty() ? "" : ",") + n;
    std::printf("committed model=%s version=%llu classes=%s\n", version.model_id.c_str(),
                static_cast<unsigned long long>(version.version), names.c_str());
    return 0;
  }
  if (command == "predict" && args.size() == 1) {
    auto p = client.Predict(ReadLandmarks(args[0]), model);
    std::printf("model=%s version=%llu hands=%zu\n", p.model_id.c_str(),
                static_cast<unsigned long long>(p.model_version), p.hands.size());
    for (const auto& h : p.hands) PrintHand("hand " + std::to_string(h.input_index), h);
    return 0;
  }
  if (command == "predict-image" && !args.empty()) {
    std::vector<std::string> images;
    for (const auto& a : args) images.push_back(ReadFile(a));
    auto p = client.PredictImages(images, model);
    for (const auto& h : p.hands) PrintHand("image " + std::to_string(h.input_index), h);
    for (auto i : p.images_without_hand) std::printf("image %u no-hand\n", i);
    return 0;
  }
  if (command == "stream" && !args.empty()) {
    std::vector<std::string> frames;
    for (const auto& a : args) frames.push_back(ReadFile(a));
    hagil::StreamOptions options;
    options.model_id = model;
    options.skip_bad_frames = true;
    client.StreamPredict(frames, options, [](const hagil::Prediction& p) {
      std::string prefix = "frame " + std::to_string(p.frame_index);
      if (!p.error.empty()) std::printf("%s error=\"%s\"\n", prefix.c_str(), p.error.c_str());
      if (p.hands.empty() && p.error.empty()) std::printf("%s no-hand\n", prefix.c_str());
      for (const auto& h : p.hands) PrintHand(prefix, h);
      std::fflush(stdout);
    });
    return 0;
  }
  if (command == "export" && !args.empty()) {
    auto m = client.ExportVersion(model, 0, args.size() > 1 ? args[1] : "");
    std::ofstream out(args[0], std::ios::binary);
    out.write(m.onnx.data(), static_cast<std::streamsize>(m.onnx.size()));
    if (!out) throw std::runtime_error("cannot write " + args[0]);
    std::string names;
    for (const auto& n : m.class_names) names += (names.empty() ? "" : ",") + n;
    std::printf("exported model=%s version=%llu target=%s bytes=%zu %s classes=%s\n", m.model_id.c_str(),
                static_cast<unsigned long long>(m.version), m.target.c_str(), m.onnx.size(), m.sha256.c_str(),
                names.c_str());
    return 0;
  }
  if (command == "bench" && !args.empty()) {
    auto all = ReadLandmarks(args[0]);
    hagil::Landmarks one;
    one.dims = all.dims;
    one.values.assign(all.values.begin(), all.values.begin() + 21 * all.dims);
    int repeat = args.size() > 1 ? std::stoi(args[1]) : 1000;
    for (int i = 0; i < std::min(repeat, 50); ++i) client.Predict(one, model);  // warm up the channel
    std::vector<double> us;
    us.reserve(repeat);
    for (int i = 0; i < repeat; ++i) {
      auto t0 = std::chrono::steady_clock::now();
      client.Predict(one, model);
      us.push_back(std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count());
    }
    std::sort(us.begin(), us.end());
    std::printf("predict_calls %d\npredict_p50_us %.1f\npredict_p90_us %.1f\n", repeat, us[us.size() / 2],
                us[us.size() * 9 / 10]);
    return 0;
  }
  return Usage();
}

}  // namespace

int main(int argc, char** argv) {
  hagil::ClientOptions options;
  std::string model, command;
  std::vector<std::string> args;
  try {
    for (int i = 1; i < argc; ++i) {
      std::string a = argv[i];
      auto next = [&]() -> std::string {
        if (i + 1 >= argc) throw std::runtime_error(a + " needs a value");
        return argv[++i];
      };
      if (!command.empty()) args.push_back(a);
      else if (a == "--target") options.target = next();
      else if (a == "--token") options.token = next();
      else if (a == "--token-file") {
        options.token = ReadFile(next());
        options.token.erase(options.token.find_last_not_of(" \n\r\t") + 1);
      } else if (a == "--tls") options.tls = true;
      else if (a == "--ca") options.root_certs_pem = ReadFile(next());
      else if (a == "--server-name") options.tls_server_name = next();
      else if (a == "--model") model = next();
      else if (a == "--help" || a == "-h") return Usage();
      else if (a.rfind("--", 0) == 0) throw std::runtime_error("unknown option " + a);
      else command = a;
    }
    if (command.empty()) return Usage();
    hagil::Client client(options);
    return Run(client, model, command, args);
  } catch (const hagil::Error& e) {
    std::fprintf(stderr, "error %s\n", e.what());
    return 3;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "hagil_example: %s\n", e.what());
    return 2;
  }
}
